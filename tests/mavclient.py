"""A plain pymavlink client for the tests: its own UDP socket, no import of the project's packages.

It is what a user's companion program would be: pymavlink's generated MAVLink 2 dialect, a socket,
and the messages of the MAVLink specification.
"""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as m2


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """UDP MAVLink 2 client bound to 127.0.0.1:port (0: a free one, see ``port``), talking to a vehicle at
    127.0.0.1:vehicle_port."""

    def __init__(self, port: int, vehicle_port: int, sysid: int = 245, compid: int = 191, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.mav = m2.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.last: dict[str, m2.MAVLink_message] = {}
        self.texts: list[tuple[int, str]] = []
        self.t_ms = 0

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: m2.MAVLink_message) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.vehicle)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle)

    def recv(self, timeout: float = 0.05) -> list[m2.MAVLink_message]:
        """Messages of the first datagram within ``timeout`` and of every datagram already waiting."""
        out: list[m2.MAVLink_message] = []
        self.sock.settimeout(timeout)
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, BlockingIOError):
                break
            self.sock.settimeout(0.0)
            for msg in self.mav.parse_buffer(data) or []:
                if isinstance(msg, m2.MAVLink_bad_data):
                    continue
                out.append(msg)
                self.last[msg.get_type()] = msg
                if hasattr(msg, "time_boot_ms"):
                    self.t_ms = msg.time_boot_ms
                if msg.get_type() == "STATUSTEXT":
                    self.texts.append((self.t_ms, msg.text))
        return out

    def wait_for(self, kind: str, timeout: float = 5.0, pred=lambda m: True) -> m2.MAVLink_message:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for msg in self.recv(0.05):
                if msg.get_type() == kind and pred(msg):
                    return msg
        raise TimeoutError(f"no {kind} within {timeout} s")

    # --- the few commands a companion sends ---
    def attitude(self, t_ms: int, thrust: float, q=(1.0, 0.0, 0.0, 0.0), mask: int = 0b111, target: int = 1) -> None:
        self.send(m2.MAVLink_set_attitude_target_message(t_ms, target, 1, mask, list(q), 0.0, 0.0, 0.0, thrust))

    def command(self, command: int, *params: float, target: int = 1) -> None:
        p = list(params) + [float("nan")] * (7 - len(params))
        self.send(m2.MAVLink_command_long_message(target, 1, command, 0, *p))

    def ack(self, command: int, timeout: float = 5.0) -> int:
        return self.wait_for("COMMAND_ACK", timeout, lambda m: m.command == command).result
