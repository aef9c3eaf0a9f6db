"""Hostile MAVLink senders for the fault campaign and its tests (loopback only).

- :class:`Intruder`: every 10 ms, frames that would hurt if applied (disarm, zero thrust, HOLD to
  the vehicle; a disarmed heartbeat and a wild attitude to the companion), packed by given codecs
  (unsigned, another key, spoofed or foreign ids).
- :class:`Flooder`: random bytes, mutated valid frames and valid frames with NaN fields, at a rate.
"""

from __future__ import annotations

import random
import socket
import threading

from pymavlink.dialects.v20 import common as mavlink2

from bridge.framing import make_mav, pack

FORCE_ARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force


class _Sender(threading.Thread):
    def __init__(self, targets: list[int], period: float) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.targets, self.period = targets, period
        self._halt = threading.Event()
        self.sent = 0

    def datagrams(self) -> list[tuple[bytes, int]]:  # (data, port)
        raise NotImplementedError

    def run(self) -> None:
        while not self._halt.wait(self.period):
            for data, port in self.datagrams():
                try:
                    self.sock.sendto(data, ("127.0.0.1", port))
                    self.sent += 1
                except OSError:
                    pass

    def close(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(5)
        self.sock.close()


class Intruder(_Sender):
    """``codecs``: (as the companion, as the vehicle) pairs; ``cport`` None leaves the companion alone."""

    def __init__(self, vport: int, cport: int | None, codecs: list, period: float = 0.01) -> None:  # noqa: ANN001
        super().__init__([vport] + ([cport] if cport else []), period)
        self.vport, self.cport, self.codecs = vport, cport, codecs

    def datagrams(self) -> list[tuple[bytes, int]]:
        out = []
        for as_ctl, as_vehicle in self.codecs:
            out.append((pack(as_ctl,
                             mavlink2.MAVLink_command_long_message(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0,
                                                                   FORCE_ARM, 0, 0, 0, 0, 0),
                             mavlink2.MAVLink_set_attitude_target_message(0xFFFFFFFF, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.0),
                             mavlink2.MAVLink_command_long_message(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0,
                                                                   0, 0)), self.vport))
            if self.cport is not None:
                out.append((pack(as_vehicle,
                                 mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                                    1, 0, mavlink2.MAV_STATE_STANDBY, 3),
                                 mavlink2.MAVLink_attitude_message(0x7FFFFFFF, 3.0, -3.0, 3.0, 50.0, 50.0, 50.0)),
                            self.cport))
        return out


class Flooder(_Sender):
    """Garbage at ``ports``: random bytes, valid frames mutated (bit flips, truncation, bad CRC) and
    valid frames with NaN/Inf fields from the real ids (seeded)."""

    def __init__(self, ports: list[int], rate: float = 500.0, seed: int = 0) -> None:
        super().__init__(ports, 1.0 / rate)
        self.rng = random.Random(seed)
        self.as_ctl, self.as_vehicle = make_mav(245, 191), make_mav(1, 1)

    def _frame(self) -> bytes:
        nan = self.rng.choice([float("nan"), float("inf"), float("-inf"), 1e38])
        msgs = [
            mavlink2.MAVLink_set_attitude_target_message(0xFFFFFFFF, 1, 1, 0, [nan, 0, 0, 0], nan, 0, 0, nan),
            mavlink2.MAVLink_attitude_message(0x7FFFFFFF, nan, 0.0, nan, 0.0, nan, 0.0),
            mavlink2.MAVLink_local_position_ned_message(0x7FFFFFFF, nan, nan, nan, 0.0, 0.0, 0.0),
            mavlink2.MAVLink_param_set_message(1, 1, b"MPC_THR_HOVER", nan, 9),
        ]
        return pack(self.rng.choice([self.as_ctl, self.as_vehicle]), self.rng.choice(msgs))

    def datagrams(self) -> list[tuple[bytes, int]]:
        kind = self.rng.randrange(3)
        if kind == 0:
            data = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 280)))
        else:
            data = bytearray(self._frame())
            if kind == 1:  # mutate a valid frame
                how = self.rng.randrange(3)
                if how == 0:
                    data[self.rng.randrange(len(data))] ^= 1 << self.rng.randrange(8)
                elif how == 1:
                    data = data[: self.rng.randrange(1, len(data))]
                else:
                    data[-1] ^= 0xFF  # wrong CRC
            data = bytes(data)
        return [(data, port) for port in self.targets]
