"""The SITL's MAVLink 2 transport: UDP sockets, per-datagram framing, signing and counters.

Each datagram is parsed on its own: frames are found by their magic byte and length, checked
(CRC, signature) one by one, and whatever does not decode is counted and skipped, so a garbage or
truncated datagram never swallows the next valid frame. The vehicle sends from its bound socket,
since clients reply to the source address. This is the only module of ``sitl_sim`` with sockets.
"""

from __future__ import annotations

import hashlib
import socket
import struct
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
MAX_DATAGRAMS_PER_POLL = 256


class SigningKeyError(ValueError):
    """A signing key file that cannot be used."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a MAVLink 2 signing key: a file of 32 raw bytes or 64 hex digits (the key is never printed)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key {path}: {exc.strerror}") from None
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(f"signing key {path} must hold 32 raw bytes or 64 hex digits (it has {len(data)} bytes)")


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
class LinkStats:
    """What arrived and what was done with it (all counts since start)."""

    datagrams: int = 0
    bytes: int = 0
    frames: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0
    bad_signature: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0
    rejected_fields: int = 0
    not_for_us: int = 0
    disallowed_sender: int = 0
    unsupported: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _signing_timestamp() -> int:
    """MAVLink 2 signing time: 10 µs units since 2015-01-01 UTC."""
    return int((time.time() - 1420070400) * 100_000)


class _VerifiedSigningMAVLink(mavlink2.MAVLink):
    """pymavlink's MAVLink with the signature verified *before* the stream timestamp is updated.

    pymavlink (2.4.50) records a frame's timestamp before checking its signature, so one forged
    frame with a large timestamp, spoofing another sender's (link, system, component), makes every
    later authentic frame of that sender look like a replay. Here only authentic frames move a
    stream's timestamp (MAVLink 2 message signing: timestamps must increase per stream; a new
    stream may start at most one minute behind our time).
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        assert key is not None
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # replayed or reordered
        if last is None and timestamp + 6_000_000 < self.signing.timestamp:
            return False  # a new stream more than a minute old
        self.signing.stream_timestamps[stream] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True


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
        self.mav = _VerifiedSigningMAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signed = signing_key is not None
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = _signing_timestamp()
            self.mav.signing.allow_unsigned_callback = None  # reject every unsigned frame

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
        mav = self.mav
        if self.signed:  # pymavlink adds 1 per frame; keep the signing clock at least at wall time
            mav.signing.timestamp = max(mav.signing.timestamp, _signing_timestamp())
        parts = []
        for msg in msgs:
            parts.append(msg.pack(mav))
            mav.seq = (mav.seq + 1) & 0xFF
        buf = b"".join(parts) if len(parts) > 1 else parts[0]
        for dest in self.destinations():
            try:
                self.sock.sendto(buf, dest)
                self.stats.frames_sent += len(parts)
            except OSError:  # includes BlockingIOError and ConnectionRefusedError
                self.stats.frames_dropped += len(parts)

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
                if self.peer is None and addr != self.remote:
                    self.peer = addr
        return out

    def parse_datagram(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Every valid frame in one datagram; everything else is counted and skipped."""
        msgs: list[mavlink2.MAVLink_message] = []
        n = len(data)
        i = 0
        st = self.stats
        while i < n:
            b = data[i]
            if b == MAGIC_V2:
                if i + 3 > n:
                    st.garbage_bytes += n - i
                    break
                total = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
            elif b == MAGIC_V1:
                if i + 2 > n:
                    st.garbage_bytes += n - i
                    break
                total = 8 + data[i + 1]
            else:
                st.garbage_bytes += 1
                i += 1
                continue
            if i + total > n:
                st.bad_frames += 1  # truncated: rescan from the next byte
                st.garbage_bytes += 1
                i += 1
                continue
            try:
                msg = self.mav.decode(bytearray(data[i : i + total]))
            except mavlink2.MAVError as exc:
                text = str(exc.message if hasattr(exc, "message") else exc)
                if "CRC" in text:
                    st.bad_crc += 1
                elif "signature" in text:
                    st.bad_signature += 1
                else:
                    st.bad_frames += 1
                st.garbage_bytes += 1
                i += 1
                continue
            except Exception:  # noqa: BLE001 - a frame must never crash the vehicle
                st.bad_frames += 1
                st.garbage_bytes += 1
                i += 1
                continue
            if isinstance(msg, mavlink2.MAVLink_unknown):
                # an id we do not know cannot be CRC-checked (no CRC_EXTRA): it may be garbage that
                # looks like a header, so it must not swallow the bytes after it
                st.unknown_messages += 1
                i += 1
                continue
            i += total
            st.frames += 1
            msgs.append(msg)
        return msgs


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that is free right now (for tests and uav-fly)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


