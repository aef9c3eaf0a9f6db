"""The hot messages' fast path against pymavlink, the codec of record: for every message of every
control period (SPEC §8) and any field values, the same frame bytes (from the message and from its
fields), and the same message back (every field, every attribute pymavlink leaves on it); bad CRCs are
refused alike; signing, MAVLink 1 and other messages are left to pymavlink."""

from __future__ import annotations

import math
import re
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m2

from bridge import hot_frames
from bridge.framing import FrameStats, make_mav, pack, parse_datagram

_INT = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767), "I": (0, 2**32 - 1),
        "i": (-2**31, 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-2**63, 2**63 - 1)}


def _codes(cls) -> list[str]:  # noqa: ANN001 - the struct code of each wire value, in wire order
    return [c for n, c in re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format) for _ in range(int(n or 1))]


def _value(code: str):  # noqa: ANN202
    if code in "fd":  # float32-exact values, and zeros that trim the payload, and the non-finite
        width = 32 if code == "f" else 64
        return st.one_of(st.just(0.0), st.floats(width=width), st.sampled_from([-0.0, math.inf, -math.inf]))
    lo, hi = _INT[code]
    return st.one_of(st.just(0), st.integers(lo, hi))


def _message(cls):  # noqa: ANN001, ANN202 - a strategy of messages of class cls, fields in any range
    codes = iter(_codes(cls))
    parts = []
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths):
        if n:
            code = next(codes)
            for _ in range(n - 1):
                next(codes)
            parts.append((name, st.lists(_value(code), min_size=n, max_size=n)))
        else:
            parts.append((name, _value(next(codes))))
    order = {name: k for k, name in enumerate(cls.fieldnames)}
    parts.sort(key=lambda p: order[p[0]])
    return st.tuples(*[s for _, s in parts]).map(lambda args: cls(*args))


def _same(a, b) -> bool:  # noqa: ANN001 - equal, NaN equal to NaN with the same bits
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, m2.MAVLink_header):
        return vars(a) == vars(b)
    return type(a) is type(b) and a == b


def _attrs_equal(a, b) -> None:  # noqa: ANN001
    va, vb = vars(a), vars(b)
    assert va.keys() == vb.keys()
    for k in va:
        assert _same(va[k], vb[k]), (k, va[k], vb[k])


@pytest.mark.parametrize("cls", hot_frames.HOT, ids=lambda c: c.msgname)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), seq=st.integers(0, 255), sysid=st.integers(1, 255), compid=st.integers(0, 255))
def test_pack_and_decode_are_pymavlinks_to_the_bit(cls, data, seq, sysid, compid):  # noqa: ANN001
    msg = data.draw(_message(cls))
    ours, theirs = make_mav(sysid, compid), make_mav(sysid, compid)
    ours.seq = theirs.seq = seq
    twin = cls(*[getattr(msg, f) for f in cls.fieldnames])
    frame = hot_frames.pack(ours, msg)
    assert frame == twin.pack(theirs)  # pymavlink's bytes
    _attrs_equal(msg, twin)  # and what pymavlink's pack leaves on the message
    fields = [getattr(twin, f) for f in cls.fieldnames]  # pack_fields: the same frame without the message
    assert hot_frames.pack_fields(ours, cls, *fields) == frame
    assert hot_frames.pack_fields(make_mav(sysid, compid, bytes(32)), cls, *fields) is None  # signing: pymavlink's
    rx = make_mav(9, 9)
    got = hot_frames.decode(rx, frame)
    want = rx.decode(bytearray(frame))
    assert type(got) is type(want)
    _attrs_equal(got, want)


@pytest.mark.parametrize("cls", hot_frames.HOT, ids=lambda c: c.msgname)
def test_a_flipped_bit_is_refused_as_pymavlink_refuses_it(cls):  # noqa: ANN001
    msg = cls(*[[0.5] * n if n else 1 for n in (
        dict(zip(cls.ordered_fieldnames, cls.array_lengths))[f] for f in cls.fieldnames)])
    frame = bytearray(msg.pack(make_mav(1, 1)))
    for k in range(1, len(frame)):
        for bit in (0, 7):
            bad = bytearray(frame)
            bad[k] ^= 1 << bit
            if bad[1] != frame[1] or bad[2] != frame[2] or bad[7:10] != frame[7:10]:
                continue  # another length, flags or id: not this message's frame any more (the framer's case)
            with pytest.raises(hot_frames.BadCrc):
                hot_frames.decode(make_mav(2, 2), bytes(bad))
            with pytest.raises(m2.MAVError, match="CRC"):
                make_mav(2, 2).decode(bad)


def test_signing_mavlink1_and_other_messages_go_to_pymavlink():
    key = bytes(range(32))
    att = m2.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    signed = make_mav(1, 1, key)
    frame = hot_frames.pack(signed, att)
    assert frame[2] & 0x01 and len(frame) == 12 + frame[1] + 13  # signed by pymavlink
    assert hot_frames.decode(make_mav(2, 2, key), frame) is None
    hb = m2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)
    assert hot_frames.pack(make_mav(1, 1), hb) == hb.pack(make_mav(1, 1))
    assert hot_frames.decode(make_mav(2, 2), hb.pack(make_mav(1, 1))) is None
    v1 = m2.MAVLink(None, 1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    assert hot_frames.decode(make_mav(2, 2), att.pack(v1, force_mavlink1=True)) is None


def test_a_datagram_of_the_period_parses_as_before():
    """The framer with the fast path: the vehicle's datagram of four frames and a corrupt one among
    them, counted as pymavlink's path counts it."""
    mav = make_mav(1, 1)
    msgs = [m2.MAVLink_attitude_message(10, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03),
            m2.MAVLink_attitude_quaternion_message(10, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03, [0.0] * 4),
            m2.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
            m2.MAVLink_highres_imu_message(10_000, 0.0, 0.0, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0xFFFF, 0)]
    data = bytearray(pack(mav, *msgs))
    n0 = len(msgs[0].pack(make_mav(1, 1)))
    data[n0 + 12] ^= 0x40  # a payload byte of the second frame
    stats = FrameStats()
    got = parse_datagram(make_mav(2, 2), bytes(data), stats)
    assert [m.get_type() for m in got] == ["ATTITUDE", "LOCAL_POSITION_NED", "HIGHRES_IMU"]
    assert stats.bad_crc == 1 and stats.frames == 3


def test_frames_nobody_reads_are_checked_counted_and_kept_whole():
    """``unread``: those period messages come back undecoded, with the header and bytes pymavlink's message
    has, counted as the decoded path counts them (a corrupt one refused alike); decoded() is pymavlink's."""
    mav = make_mav(1, 1)
    msgs = [m2.MAVLink_attitude_message(10, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03),
            m2.MAVLink_attitude_quaternion_message(10, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03, [0.0] * 4),
            m2.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
            m2.MAVLink_highres_imu_message(10_000, 0.0, 0.0, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0xFFFF, 0)]
    data = pack(mav, *msgs) * 2
    unread = frozenset({m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, m2.MAVLINK_MSG_ID_HIGHRES_IMU})
    a, b = FrameStats(), FrameStats()
    full, lazy = parse_datagram(make_mav(2, 2), data, a), parse_datagram(make_mav(2, 2), data, b, unread)
    assert vars(a) == vars(b) and len(full) == len(lazy) == 8
    for f, z in zip(full, lazy):
        assert (z.get_msgId(), z.get_type(), z.get_srcSystem(), z.get_srcComponent(), z.get_seq(), z.get_msgbuf()) == \
            (f.get_msgId(), f.get_type(), f.get_srcSystem(), f.get_srcComponent(), f.get_seq(), f.get_msgbuf())
        assert isinstance(z, hot_frames.Unread) == (f.get_msgId() in unread)
        if isinstance(z, hot_frames.Unread):
            _attrs_equal(z.decoded(), make_mav(3, 3).decode(bytearray(f.get_msgbuf())))
    bad = bytearray(data)
    n0 = len(msgs[0].pack(make_mav(1, 1)))
    bad[n0 + 12] ^= 0x40  # a payload byte of the first ATTITUDE_QUATERNION
    a, b = FrameStats(), FrameStats()
    full, lazy = parse_datagram(make_mav(2, 2), bytes(bad), a), parse_datagram(make_mav(2, 2), bytes(bad), b, unread)
    assert vars(a) == vars(b) and a.bad_crc == 1 and [m.get_type() for m in full] == [m.get_type() for m in lazy]


def test_a_field_named_id_is_not_the_message_id():
    """HIGHRES_IMU has a field ``id`` (the IMU's): with the ATTITUDE's message id in it, still HIGHRES_IMU's frame."""
    imu = m2.MAVLink_highres_imu_message(10_000, 0.5, 0.0, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0xFFFF,
                                         m2.MAVLINK_MSG_ID_ATTITUDE)
    frame = hot_frames.pack(make_mav(1, 1), imu)
    assert frame == m2.MAVLink_highres_imu_message(*[getattr(imu, f) for f in imu.fieldnames]).pack(make_mav(1, 1))
    assert hot_frames.decode(make_mav(2, 2), frame).get_type() == "HIGHRES_IMU"


@settings(max_examples=200, deadline=None)
@given(data=st.data(), n=st.integers(1, 6), damage=st.sampled_from(["none", "flip", "cut", "garbage", "heartbeat"]),
       lazy=st.booleans())
def test_a_whole_datagram_in_one_pass_is_the_framers_reading_of_it(data, n, damage, lazy):  # noqa: ANN001
    """hot_frames.parse (the one-pass reading of a datagram of hot frames) gives what the framer's frame-by-frame
    path gives, messages and counts; a datagram it cannot take whole (a flipped bit, a cut, garbage, another
    message) is left to the framer (None)."""
    from bridge import framing

    msgs = [data.draw(_message(data.draw(st.sampled_from(hot_frames.HOT)))) for _ in range(n)]
    raw = bytearray(pack(make_mav(1, 1), *msgs))
    if damage == "flip":
        k = data.draw(st.integers(0, len(raw) - 1))
        raw[k] ^= 1 << data.draw(st.integers(0, 7))
    elif damage == "cut":
        del raw[data.draw(st.integers(1, len(raw) - 1)):]
    elif damage == "garbage":
        raw += b"\x00\xfd\x01"
    elif damage == "heartbeat":
        raw += m2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(make_mav(1, 1))
    raw = bytes(raw)
    unread = frozenset({m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, m2.MAVLINK_MSG_ID_HIGHRES_IMU}) if lazy else frozenset()
    fast = hot_frames.parse(make_mav(2, 2), raw, unread)
    if damage == "none":
        assert fast is not None and len(fast) == n
    elif damage in ("garbage", "heartbeat"):
        assert fast is None
    a, b = FrameStats(), FrameStats()
    got = parse_datagram(make_mav(2, 2), raw, a, unread)
    want = framing._parse(make_mav(2, 2), raw, b, stream=False, unread=unread)[0]
    assert vars(a) == vars(b)
    assert [type(m) for m in got] == [type(m) for m in want]
    for g, w in zip(got, want):
        if isinstance(w, hot_frames.Unread):
            assert (g._frame, g._name) == (w._frame, w._name)
        else:
            _attrs_equal(g, w)
