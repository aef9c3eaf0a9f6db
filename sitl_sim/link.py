"""The SITL's MAVLink 2 transport: UDP sockets and counters, with the framing both processes share
(:mod:`bridge.framing`: each datagram parsed on its own, signatures verified before the replay
clock moves). The vehicle sends from its bound socket, since clients reply to the source address.
This is the only module of ``sitl_sim`` with sockets.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from bridge.framing import FrameStats, SigningKeyError, load_signing_key, make_mav, pack, parse_datagram

__all__ = ["LinkStats", "UdpEndpoint", "SigningKeyError", "load_signing_key", "parse_hostport", "free_udp_port", "free_tcp_port"]

MAX_DATAGRAMS_PER_POLL = 256


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    """'HOST:PORT' (or 'PORT') -> (host, port), with an error that says what was expected."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{what} must be HOST:PORT or PORT, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{what}: port {p} out of range 0-65535")
    return (host or "127.0.0.1", p)


@dataclass
class LinkStats(FrameStats):
    """What arrived and what was done with it (all counts since start)."""

    rejected_fields: int = 0
    not_for_us: int = 0
    disallowed_sender: int = 0
    unsupported: int = 0
    setpoints_ignored: int = 0  # well-formed setpoints the firmware does not take (its mode, type_mask)
    frames_sent: int = 0
    frames_dropped: int = 0


class UdpEndpoint:
    """One MAVLink 2 link over a bound UDP socket.

    ``local``: address to bind (port 0 picks a free one); ``remote``: where telemetry goes. A client
    that reaches us from another address (e.g. ``udpout:`` to our port) is answered there too.
    """

    def __init__(
        self,
        name: str,
        local: tuple[str, int],
        remote: tuple[str, int] | None,
        sysid: int,
        compid: int = 1,
        signing_key: bytes | None = None,
    ) -> None:
        self.name = name
        self.stats = LinkStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(local)
        except OSError as exc:
            self.sock.close()
            raise OSError(
                exc.errno, f"{name} link: cannot bind UDP {local[0]}:{local[1]} ({exc.strerror}); "
                "is another uav-sitl or PX4 SITL running? choose another --local port"
            ) from None
        self.sock.setblocking(False)
        self.local = self.sock.getsockname()
        self.remote = remote
        self.peer: tuple[str, int] | None = None
        self.peer_allowed = None  # callable(msg) -> bool: may this sender become the peer? (None: any)
        self.mav = make_mav(sysid, compid, signing_key)
        self.signed = signing_key is not None

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # ----------------------------------------------------------------- sending
    def destinations(self) -> list[tuple[str, int]]:
        out = [self.remote] if self.remote is not None else []
        if self.peer is not None and self.peer != self.remote:
            out.append(self.peer)
        return out

    def send(self, *msgs: mavlink2.MAVLink_message) -> None:
        """Pack (and sign) messages and send them to every destination in one datagram.

        Several frames in one datagram is how PX4 sends over UDP too; every MAVLink parser takes
        them. A full socket buffer drops the datagram (UDP semantics), counted as not sent.
        """
        buf = pack(self.mav, *msgs)
        nframes = len(msgs)
        for dest in self.destinations():
            try:
                self.sock.sendto(buf, dest)
                self.stats.frames_sent += nframes
            except OSError:  # includes BlockingIOError and ConnectionRefusedError
                self.stats.frames_dropped += nframes

    # ----------------------------------------------------------------- receiving
    def poll(self) -> list[tuple[mavlink2.MAVLink_message, tuple[str, int]]]:
        """Read every waiting datagram (bounded) and return the valid frames with their sources."""
        out: list[tuple[mavlink2.MAVLink_message, tuple[str, int]]] = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionResetError:  # ICMP port unreachable from an earlier send
                continue
            self.stats.datagrams += 1
            self.stats.bytes += len(data)
            for msg in self.parse_datagram(data):
                out.append((msg, addr))
                if self.peer is None and addr != self.remote and (self.peer_allowed is None or self.peer_allowed(msg)):
                    self.peer = addr  # answered there from now on (a client reaching us by udpout)
        return out

    def parse_datagram(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Every valid frame in one datagram; everything else is counted and skipped."""
        return parse_datagram(self.mav, data, self.stats)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that is free right now (for tests and uav-fly)."""
    return _free_port(socket.SOCK_DGRAM, host)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free right now (e.g. a Zenoh endpoint in a test)."""
    return _free_port(socket.SOCK_STREAM, host)


def _free_port(kind: int, host: str) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


