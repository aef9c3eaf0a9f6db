"""The SITL's MAVLink 2 transport: UDP sockets (and a TCP server, as ArduPilot SITL's port 5760) and
counters, with the framing both processes share (:mod:`bridge.framing`: each datagram parsed on its
own, a TCP stream frame by frame; signatures verified before the replay clock moves). The vehicle
sends from its bound socket, since clients reply to the source address. This is the only module of
``sitl_sim`` with sockets.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from bridge.framing import (FrameStats, SigningKeyError, load_signing_key, make_mav, pack, pack_field_frames, parse_datagram,
                            parse_stream)

__all__ = ["LinkStats", "UdpEndpoint", "TcpServerEndpoint", "SigningKeyError", "load_signing_key", "parse_hostport", "free_udp_port", "free_tcp_port"]

MAX_DATAGRAMS_PER_POLL = 256
MAX_TCP_BACKLOG = 1 << 20  # [bytes] unsent to a TCP client before it is dropped as not reading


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

    def selectables(self) -> list[socket.socket]:
        """The sockets a wait should wake on."""
        return [self.sock]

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
        self.send_frames(pack(self.mav, *msgs), len(msgs))

    def send_fields(self, items: list[tuple[type, tuple]]) -> None:
        """:meth:`send` of ``cls(*fields)`` for each ``(cls, fields)``, the messages made only where
        pymavlink packs them (:func:`bridge.framing.pack_field_frames`)."""
        self.send_frames(b"".join(pack_field_frames(self.mav, items)), len(items))

    def send_frames(self, buf: bytes, nframes: int) -> None:
        """:meth:`send` of ``nframes`` frames already packed by this link's codec into ``buf``."""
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


class TcpServerEndpoint:
    """One MAVLink 2 link as a TCP server (ArduPilot SITL serves its first port, 5760, so): one client at
    a time, its stream parsed frame by frame; a client that stops reading (over 1 MB unsent) or hangs
    up is dropped and the next one accepted. The same members as :class:`UdpEndpoint`."""

    def __init__(self, name: str, local: tuple[str, int], sysid: int, compid: int = 1,
                 signing_key: bytes | None = None) -> None:
        self.name = name
        self.stats = LinkStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind(local)
            self.sock.listen(1)
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"{name} link: cannot listen on TCP {local[0]}:{local[1]} ({exc.strerror}); "
                          "is an ArduPilot SITL running? choose another --tcp port") from None
        self.sock.setblocking(False)
        self.local = self.sock.getsockname()
        self.remote = None
        self.peer: tuple[str, int] | None = None
        self.peer_allowed = None  # as UdpEndpoint's (a TCP client is answered whoever it is)
        self.client: socket.socket | None = None
        self._rx = b""
        self._tx = b""
        self.mav = make_mav(sysid, compid, signing_key)
        self.signed = signing_key is not None
        self.clients = 0  # accepted since start

    def fileno(self) -> int:
        return self.sock.fileno()

    def selectables(self) -> list[socket.socket]:
        return [self.sock] + ([self.client] if self.client is not None else [])

    def close(self) -> None:
        self._drop()
        self.sock.close()

    def _drop(self) -> None:
        if self.client is not None:
            self.client.close()
        self.client, self.peer, self._rx, self._tx = None, None, b"", b""

    def _flush(self) -> None:
        while self._tx and self.client is not None:
            try:
                n = self.client.send(self._tx)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop()
                return
            self._tx = self._tx[n:]

    def send(self, *msgs: mavlink2.MAVLink_message) -> None:
        """Pack (and sign) and queue for the client; nothing is sent while none is connected."""
        if self.client is None:
            self.stats.frames_dropped += len(msgs)
            return
        self.send_frames(pack(self.mav, *msgs), len(msgs))

    def send_fields(self, items: list[tuple[type, tuple]]) -> None:
        """:meth:`send` of ``cls(*fields)`` for each ``(cls, fields)`` (nothing packed while no client)."""
        if self.client is None:
            self.stats.frames_dropped += len(items)
            return
        self.send_frames(b"".join(pack_field_frames(self.mav, items)), len(items))

    def send_frames(self, buf: bytes, nframes: int) -> None:
        """:meth:`send` of ``nframes`` frames already packed by this link's codec into ``buf``."""
        if self.client is None:
            self.stats.frames_dropped += nframes
            return
        self._tx += buf
        self.stats.frames_sent += nframes
        self._flush()
        if len(self._tx) > MAX_TCP_BACKLOG:
            self.stats.frames_dropped += nframes
            self._drop()

    def poll(self) -> list[tuple[mavlink2.MAVLink_message, tuple[str, int]]]:
        """Accept a waiting client (if none is connected) and return the frames it sent."""
        if self.client is None:
            try:
                conn, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return []
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client, self.peer = conn, addr
            self.clients += 1
        out: list[tuple[mavlink2.MAVLink_message, tuple[str, int]]] = []
        self._flush()
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            if self.client is None:
                break
            try:
                data = self.client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop()
                break
            if not data:  # the client hung up
                self._drop()
                break
            self.stats.datagrams += 1
            self.stats.bytes += len(data)
            msgs, self._rx = parse_stream(self.mav, self._rx + data, self.stats)
            out.extend((m, self.peer) for m in msgs)
        return out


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


