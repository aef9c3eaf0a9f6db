"""The frames of every control period, packed and parsed in one step each instead of pymavlink's
general path: ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and HIGHRES_IMU (the vehicle's
telemetry), SET_ATTITUDE_TARGET and SET_ACTUATOR_CONTROL_TARGET (the companion's setpoints).

pymavlink stays the codec of record: the messages are its own classes, built from its own struct,
field order, CRC_EXTRA and CRC function (fastcrc's MCRF4XX where pymavlink uses it), and
tests/bridge/test_hot_frames.py holds every field, every byte and every attribute of the result
equal to pymavlink's ``pack`` and ``decode``. Only unsigned MAVLink 2 frames take this path; a
signing link, MAVLink 1 and every other message go through pymavlink. No sockets here.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, msgid (24 bits)
_CRC = struct.Struct("<H")
_crc16 = getattr(mavlink2, "mcrf4xx", None)


def _crc_slow(buf: bytes, crc: int) -> int:
    c = mavlink2.x25crc()
    c.crc = crc
    c.accumulate(buf)
    return c.crc


crc16 = _crc16 if _crc16 is not None else _crc_slow  # (buf, start) -> CRC-16/MCRF4XX, as pymavlink's x25crc


@dataclass(frozen=True)
class _Plan:
    """How one message class goes to and from the wire."""

    cls: type
    body: struct.Struct
    crc_extra: bytes
    wire: tuple[tuple[str, int], ...]  # (field, array length or 0) in wire order, for packing
    fields: tuple[tuple[int, int], ...]  # (start in the unpacked tuple, array length or 0), constructor order
    get: Callable  # msg -> its fields' values in wire order (arrays as lists)
    arrays: tuple[tuple[int, int], ...]  # (position in get's tuple, length) of each array field, last first
    scalars: Callable | None  # unpacked tuple -> the constructor's arguments, where no field is an array
    to_wire: Callable  # the constructor's arguments -> the fields in wire order (arrays as they are)


def _plan(cls: type) -> _Plan:
    lengths = cls.lengths  # per wire field
    if "s" in cls.unpacker.format or "c" in cls.unpacker.format:
        raise ValueError(f"{cls.msgname} has character fields: not a hot message")
    fields = []
    for order in cls.orders:  # constructor order -> wire field, as pymavlink's decode reads them
        start = sum(lengths[:order])
        fields.append((start, lengths[order] if lengths[order] > 1 else 0))
    wire = tuple((name, n) for name, n in zip(cls.ordered_fieldnames, cls.array_lengths))
    arrays = tuple((k, n) for k, (_, n) in reversed(list(enumerate(wire))) if n)
    get = operator.attrgetter(*(name for name, _ in wire))
    scalars = None if arrays else operator.itemgetter(*(start for start, _ in fields))
    to_wire = operator.itemgetter(*(cls.fieldnames.index(name) for name, _ in wire))
    return _Plan(cls, cls.unpacker, bytes((cls.crc_extra,)), wire, tuple(fields), get, arrays, scalars, to_wire)


HOT = (
    mavlink2.MAVLink_attitude_message,
    mavlink2.MAVLink_attitude_quaternion_message,
    mavlink2.MAVLink_local_position_ned_message,
    mavlink2.MAVLink_highres_imu_message,
    mavlink2.MAVLink_set_attitude_target_message,
    mavlink2.MAVLink_set_actuator_control_target_message,
)
PLANS = {cls.id: _plan(cls) for cls in HOT}


def _wire(p: _Plan, values: tuple) -> tuple | list:
    """The wire-order values (arrays as they are) flattened for the payload's struct."""
    if p.arrays:
        values = list(values)
        for k, n in p.arrays:  # (last first: the positions before stay valid)
            values[k : k + 1] = values[k][:n]
    return values


def _frame(mav: mavlink2.MAVLink, p: _Plan, values: tuple | list) -> tuple[bytes, bytes, int]:
    """(frame, payload, CRC) of one unsigned MAVLink 2 frame with the link's sequence number and ids."""
    payload = p.body.pack(*values).rstrip(b"\x00") or b"\x00"  # MAVLink 2 trims trailing zeros, keeps one byte
    mid = p.cls.id
    head = _HEADER.pack(0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, mid & 0xFFFF, mid >> 16)
    body = head + payload
    crc = crc16(body[1:] + p.crc_extra, 0xFFFF)
    return body + _CRC.pack(crc), payload, crc


def pack(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> bytes:
    """``msg.pack(mav)`` for an unsigned link: the same frame bytes and the same attributes left on the
    message (its header, payload, buffer and CRC). Other messages and signing links: pymavlink's pack."""
    cls = type(msg)  # (its class id: HIGHRES_IMU has a field named "id")
    p = PLANS.get(cls.id) if not mav.signing.sign_outgoing else None
    if p is None:
        return msg.pack(mav)
    frame, payload, crc = _frame(mav, p, _wire(p, p.get(msg)))
    msg._payload = payload
    msg._header = mavlink2.MAVLink_header(cls.id, 0, 0, len(payload), mav.seq, mav.srcSystem, mav.srcComponent)
    msg._msgbuf = bytearray(frame)
    msg._crc = crc
    return frame


def pack_fields(mav: mavlink2.MAVLink, cls: type, *fields) -> bytes | None:  # noqa: ANN002
    """``cls(*fields).pack(mav)`` (``fields`` in the constructor's order) without making the message, for
    an unsigned link and a hot message; None otherwise (make the message and :func:`pack` it)."""
    p = PLANS.get(cls.id) if not mav.signing.sign_outgoing else None
    if p is None:
        return None
    return _frame(mav, p, _wire(p, p.to_wire(fields)))[0]


def parse(mav: mavlink2.MAVLink, data: bytes, unread: frozenset[int] = frozenset()) -> list | None:
    """:func:`bridge.framing.parse_datagram`'s messages for a datagram made only of whole unsigned MAVLink 2
    frames of hot messages whose CRCs hold (those whose ids are in ``unread`` as :class:`Unread`), in one
    pass; None for any other datagram, which the general parser then reads from its start."""
    out = []
    i, n = 0, len(data)
    while i < n:
        end = i + 12 + data[i + 1] if n - i >= 12 else n + 1
        if end > n:
            return None
        frame = data[i:end]
        try:
            checked = _checked(mav, frame)
        except BadCrc:
            return None
        if checked is None:
            return None
        p, mid, crc = checked
        out.append(Unread(bytes(frame), p.cls.msgname) if mid in unread else _message(p, mid, crc, frame))
        i = end
    return out


class BadCrc(Exception):
    """The frame's CRC does not match its contents."""


class Unread:
    """A checked frame of a period message its receiver never reads (e.g. a companion's HIGHRES_IMU): its
    header and bytes as a message gives them, its fields decoded only if :meth:`decoded` is called."""

    __slots__ = ("_frame", "_name")

    def __init__(self, frame: bytes, name: str) -> None:
        self._frame, self._name = frame, name

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's names
        f = self._frame
        return f[7] | f[8] << 8 | f[9] << 16

    def get_type(self) -> str:
        return self._name

    def get_srcSystem(self) -> int:  # noqa: N802
        return self._frame[5]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._frame[6]

    def get_seq(self) -> int:
        return self._frame[4]

    def get_msgbuf(self) -> bytearray:
        return bytearray(self._frame)

    def decoded(self) -> mavlink2.MAVLink_message:
        """The message pymavlink's decode gives for the frame."""
        return decode(mavlink2.MAVLink(None), self._frame)


def _checked(mav: mavlink2.MAVLink, frame: bytes) -> tuple[_Plan, int, int] | None:
    """(plan, message id, CRC) of one whole unsigned MAVLink 2 frame of a hot message whose CRC holds
    (:class:`BadCrc` otherwise); None where pymavlink must decode it (signing, MAVLink 1, flags, another
    message)."""
    if frame[0] != 0xFD or frame[2] != 0 or mav.signing.secret_key is not None:
        return None
    mid = frame[7] | frame[8] << 8 | frame[9] << 16
    p = PLANS.get(mid)
    if p is None:
        return None
    mlen = frame[1]
    crc = frame[10 + mlen] | frame[11 + mlen] << 8
    if crc16(bytes(frame[1 : 10 + mlen]) + p.crc_extra, 0xFFFF) != crc:
        raise BadCrc(f"invalid MAVLink CRC in msgID {mid}")
    return p, mid, crc


def check(mav: mavlink2.MAVLink, frame: bytes) -> Unread | None:
    """:func:`decode` without the fields: an :class:`Unread` for one whole unsigned MAVLink 2 frame of a
    hot message whose CRC holds (raises :class:`BadCrc` as decode does); None where decode would give
    None (pymavlink must decode it)."""
    checked = _checked(mav, frame)
    return None if checked is None else Unread(bytes(frame), checked[0].cls.msgname)


def decode(mav: mavlink2.MAVLink, frame: bytes) -> mavlink2.MAVLink_message | None:
    """``mav.decode(bytearray(frame))`` for one whole unsigned MAVLink 2 frame of a hot message (the same
    message, fields and attributes); None where pymavlink must decode it (signing, MAVLink 1, flags,
    another message). Raises :class:`BadCrc` as pymavlink raises its CRC error."""
    checked = _checked(mav, frame)
    if checked is None:
        return None
    return _message(*checked, frame)


def _message(p: _Plan, mid: int, crc: int, frame: bytes) -> mavlink2.MAVLink_message:
    """The message of one checked frame (see :func:`decode`)."""
    mlen = frame[1]
    size = p.body.size
    payload = frame[10 : 10 + mlen]
    if mlen < size:
        payload = payload + bytes(size - mlen)
    t = p.body.unpack(payload[:size])
    if p.scalars is not None:  # no array fields: the constructor's arguments in one step
        m = p.cls(*p.scalars(t))
    else:
        m = p.cls(*[t[start] if not n else list(t[start : start + n]) for start, n in p.fields])
    buf = bytearray(frame)
    m._msgbuf = buf
    m._payload = buf[6:-2]
    m._crc = crc
    m._header = mavlink2.MAVLink_header(mid, 0, frame[3], mlen, frame[4], frame[5], frame[6])
    return m
