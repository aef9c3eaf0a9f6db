"""MAVLink 2 framing shared by both processes (the SITL's link and the companion's).

- :func:`parse_datagram` (and :func:`parse_stream` for TCP): every valid frame of one datagram, found by magic byte and length and
  checked one by one (CRC, signature); whatever does not decode is counted and skipped, so garbage or
  a truncated frame never swallows the next valid one. A frame of an unknown message id cannot be
  CRC-checked, so it is skipped byte-wise too.
- :class:`VerifiedSigningMAVLink`: pymavlink's codec with the signature verified before the replay
  timestamp moves (see its docstring), and :func:`pack` keeping the signing clock at wall time.
- :func:`load_signing_key`: a 32-byte key from a file (never printed).
- :func:`loggable_frame`: what a log may keep of a frame (no SETUP_SIGNING, no signatures).
- :func:`param_to_wire`, :func:`param_from_wire`: an integer parameter in PARAM_VALUE / PARAM_SET's
  float field, as PX4 puts it (its bytes, "bytewise") or ArduPilot (the number, "C cast").

The messages of every control period go through :mod:`bridge.hot_frames` (pymavlink's bytes and
objects, in one step each); everything else through pymavlink. No sockets here.
"""

from __future__ import annotations

import hashlib
import struct
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

from bridge import events as _events  # noqa: F401 - EVENT and CURRENT_EVENT_SEQUENCE into the dialect
from bridge import hot_frames

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE


@dataclass
class FrameStats:
    """What :func:`parse_datagram` saw (both processes' link counters extend this)."""

    datagrams: int = 0
    bytes: int = 0
    frames: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0
    bad_signature: int = 0  # every frame refused by signing; of them:
    unsigned: int = 0  # ... carried no signature
    replayed: int = 0  # ... signed, but its timestamp was not newer than its stream's (a replay)
    bad_frames: int = 0
    unknown_messages: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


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


def signing_timestamp() -> int:
    """MAVLink 2 signing time: 10 µs units since 2015-01-01 UTC."""
    return int((time.time() - 1420070400) * 100_000)


class VerifiedSigningMAVLink(mavlink2.MAVLink):
    """pymavlink's MAVLink with the signature verified *before* the stream timestamp is updated.

    pymavlink (2.4.50) records a frame's timestamp before checking its signature, so one forged
    frame with a large timestamp, spoofing another sender's (link, system, component), makes every
    later authentic frame of that sender look like a replay. Here only authentic frames move a
    stream's timestamp (MAVLink 2 message signing: timestamps must increase per stream; a new
    stream may start at most one minute behind our time).
    """

    reject_reason: str | None = None  # why the last check_signature refused a frame (for the counters)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        assert key is not None
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            self.reject_reason = "signature"
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            self.reject_reason = "replay"  # replayed or reordered
            return False
        if last is None and timestamp + 6_000_000 < self.signing.timestamp:
            self.reject_reason = "replay"  # a new stream more than a minute old
            return False
        self.signing.stream_timestamps[stream] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True



def make_mav(sysid: int, compid: int, signing_key: bytes | None = None) -> VerifiedSigningMAVLink:
    """A codec for our (sysid, compid); with a key it signs everything and accepts only signed frames."""
    mav = VerifiedSigningMAVLink(None, srcSystem=sysid, srcComponent=compid)
    if signing_key is not None:
        mav.signing.secret_key = signing_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = signing_timestamp()
        mav.signing.allow_unsigned_callback = None  # reject every unsigned frame
    return mav


def loggable_frame(raw: bytes) -> bytes | None:
    """A frame as it may be written to a log: SETUP_SIGNING (it carries the key) -> None; a signed
    frame -> the same frame unsigned (signature block removed, flag cleared, CRC recomputed), so a
    log holds nothing to replay. MAVLink 1 frames cannot be signed and pass unchanged."""
    raw = bytes(raw)
    if len(raw) < 12 or raw[0] != MAGIC_V2:
        return raw
    msgid = raw[7] | raw[8] << 8 | raw[9] << 16
    if msgid == mavlink2.MAVLINK_MSG_ID_SETUP_SIGNING:
        return None
    if not raw[2] & 0x01:
        return raw
    entry = mavlink2.mavlink_map.get(msgid)
    if entry is None:
        return None
    body = bytearray(raw[: 10 + raw[1]])
    body[2] &= 0xFE
    crc = x25crc(bytes(body[1:]))
    crc.accumulate(struct.pack("B", entry.crc_extra))
    return bytes(body) + struct.pack("<H", crc.crc)


#: MAV_PARAM_TYPE of the integers -> their struct format (little endian, as on the wire)
_PARAM_INT_FORMATS = {
    mavlink2.MAV_PARAM_TYPE_UINT8: "<B", mavlink2.MAV_PARAM_TYPE_INT8: "<b",
    mavlink2.MAV_PARAM_TYPE_UINT16: "<H", mavlink2.MAV_PARAM_TYPE_INT16: "<h",
    mavlink2.MAV_PARAM_TYPE_UINT32: "<I", mavlink2.MAV_PARAM_TYPE_INT32: "<i",
}


def param_to_wire(value: float, ptype: int, bytewise: bool) -> float:
    """The param_value field for ``value`` of MAV_PARAM_TYPE ``ptype``: a float as itself; an integer as
    itself (ArduPilot) or, ``bytewise`` (PX4), as the float whose four bytes are the integer's. (An INT32 whose
    bytes are a signalling NaN, -8388607 ... -4194305 and 2139095041 ... 2143289343, comes back quietened: a
    Python float cannot hold it, in pymavlink neither.)"""
    fmt = _PARAM_INT_FORMATS.get(ptype)
    if not bytewise or fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def param_from_wire(field: float, ptype: int, bytewise: bool) -> float:
    """The value a param_value field carries (the inverse of :func:`param_to_wire`)."""
    fmt = _PARAM_INT_FORMATS.get(ptype)
    if not bytewise or fmt is None:
        return float(field)
    raw = struct.pack("<f", field)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


def pack_frames(mav: mavlink2.MAVLink, *msgs: mavlink2.MAVLink_message) -> list[bytes]:
    """One frame per message, sequence numbers advanced, signed if set up."""
    if mav.signing.sign_outgoing:  # pymavlink adds 1 per frame; keep the signing clock at wall time
        mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp())
    parts = []
    for msg in msgs:
        parts.append(hot_frames.pack(mav, msg))  # pymavlink's bytes (its pack for all but the hot messages)
        mav.seq = (mav.seq + 1) & 0xFF
    return parts


def pack_field_frames(mav: mavlink2.MAVLink, items: list[tuple[type, tuple]]) -> list[bytes]:
    """:func:`pack_frames` of ``cls(*fields)`` for each ``(cls, fields)`` of ``items`` (the constructor's
    order): the same bytes, the messages made only where pymavlink packs them (signing, other messages)."""
    if mav.signing.sign_outgoing:
        return pack_frames(mav, *[cls(*fields) for cls, fields in items])
    parts = []
    for cls, fields in items:
        frame = hot_frames.pack_fields(mav, cls, *fields)
        parts.append(frame if frame is not None else hot_frames.pack(mav, cls(*fields)))
        mav.seq = (mav.seq + 1) & 0xFF
    return parts


def pack(mav: mavlink2.MAVLink, *msgs: mavlink2.MAVLink_message) -> bytes:
    """Frames of ``msgs`` back to back (one datagram)."""
    return b"".join(pack_frames(mav, *msgs))


def parse_datagram(mav: mavlink2.MAVLink, data: bytes, st,  # noqa: ANN001
                   unread: frozenset[int] = frozenset()) -> list[mavlink2.MAVLink_message]:
    """Every valid frame in one datagram; everything else is counted in ``st`` (a stats object with
    garbage_bytes, bad_crc, bad_signature, bad_frames, unknown_messages, frames) and skipped. Frames of
    the period messages whose ids are in ``unread`` are checked, counted and returned as
    :class:`bridge.hot_frames.Unread` (their fields undecoded)."""
    fast = hot_frames.parse(mav, data, unread)  # a period's datagram: every frame hot, whole and sound
    if fast is not None:
        st.frames += len(fast)
        return fast
    return _parse(mav, data, st, stream=False, unread=unread)[0]


def parse_stream(mav: mavlink2.MAVLink, data: bytes, st) -> tuple[list[mavlink2.MAVLink_message], bytes]:  # noqa: ANN001
    """A byte stream's (TCP's) valid frames so far, and the bytes of a frame not yet complete at its end
    (to prepend to the next read); the rest is counted and skipped as in :func:`parse_datagram`."""
    return _parse(mav, data, st, stream=True)


def _parse(mav: mavlink2.MAVLink, data: bytes, st, stream: bool,  # noqa: ANN001
           unread: frozenset[int] = frozenset()) -> tuple[list[mavlink2.MAVLink_message], bytes]:
    msgs: list[mavlink2.MAVLink_message] = []
    n = len(data)
    i = 0
    while i < n:
        b = data[i]
        if b == MAGIC_V2:
            if i + 3 > n:
                if stream:
                    return msgs, bytes(data[i:])
                st.garbage_bytes += n - i
                break
            total = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif b == MAGIC_V1:
            if i + 2 > n:
                if stream:
                    return msgs, bytes(data[i:])
                st.garbage_bytes += n - i
                break
            total = 8 + data[i + 1]
        else:
            st.garbage_bytes += 1
            i += 1
            continue
        if i + total > n:
            if stream:  # the rest of it has not arrived yet
                return msgs, bytes(data[i:])
            st.bad_frames += 1  # truncated: rescan from the next byte
            st.garbage_bytes += 1
            i += 1
            continue
        mav.reject_reason = None
        try:
            frame = data[i : i + total]
            if unread and b == MAGIC_V2 and (data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16) in unread:
                msg = hot_frames.check(mav, frame)  # nobody reads its fields: checked, not decoded
                if msg is None:
                    msg = hot_frames.decode(mav, frame)
            else:
                msg = hot_frames.decode(mav, frame)  # the period's telemetry and setpoints; None: pymavlink's decode
            if msg is None:
                msg = mav.decode(bytearray(frame))
        except hot_frames.BadCrc:
            st.bad_crc += 1
            st.garbage_bytes += 1
            i += 1
            continue
        except mavlink2.MAVError as exc:
            text = str(exc.message if hasattr(exc, "message") else exc)
            if "CRC" in text:
                st.bad_crc += 1
            elif "signature" in text:
                st.bad_signature += 1
                reason = getattr(mav, "reject_reason", None)
                if reason == "replay":
                    st.replayed += 1
                elif reason is None:  # no signature was checked: the frame carried none
                    st.unsigned += 1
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
    return msgs, b""
