"""MAVLink 2 signing in the framing both processes share: the pymavlink in use has the replay fix,
our codec verifies before it trusts a timestamp, the counters say why a frame was refused, and
what goes to a log carries no signature and no key."""

from __future__ import annotations

import importlib.metadata
import struct

import pytest
from pymavlink.dialects.v20 import common as m2

from bridge.framing import FrameStats, loggable_frame, make_mav, pack, parse_datagram

KEY = bytes(range(32))


def _attitude(mav) -> bytes:  # noqa: ANN001
    return pack(mav, m2.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))


def _stock_receiver() -> m2.MAVLink:
    rx = m2.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = 1
    return rx


def test_the_pymavlink_in_use_rejects_replays_itself():
    # pymavlink#961 (fixed by #1087, first released in 2.4.48): the stream timestamp was recorded only
    # for a stream's first frame, so every later frame could be replayed. pyproject pins >= 2.4.50.
    version = tuple(int(x) for x in importlib.metadata.version("pymavlink").split(".")[:3])
    assert version >= (2, 4, 48)
    tx = make_mav(1, 1, KEY)
    first, second = _attitude(tx), _attitude(tx)
    rx = _stock_receiver()
    rx.decode(bytearray(first))
    rx.decode(bytearray(second))
    with pytest.raises(m2.MAVError):
        rx.decode(bytearray(first))  # replayed after a newer frame of the same stream


def test_a_forged_frame_cannot_lock_a_sender_out():
    tx = make_mav(1, 1, KEY)
    genuine = _attitude(tx)
    forged = bytearray(genuine)
    forged[-12:-6] = struct.pack("<IH", 0xFFFFFFFF, 0xFFFF)  # a far-future timestamp, garbage signature
    stock = _stock_receiver()
    with pytest.raises(m2.MAVError):
        stock.decode(bytearray(forged))
    with pytest.raises(m2.MAVError):
        stock.decode(bytearray(genuine))  # stock pymavlink 2.4.50: the forgery moved the stream's clock
    ours, st = make_mav(2, 1, KEY), FrameStats()
    assert parse_datagram(ours, bytes(forged), st) == [] and st.bad_signature == 1
    assert len(parse_datagram(ours, genuine, st)) == 1  # ours verifies first: the sender still gets through


def test_the_counters_say_why_a_frame_was_refused():
    rx, st = make_mav(2, 1, KEY), FrameStats()
    signed = _attitude(make_mav(1, 1, KEY))
    assert len(parse_datagram(rx, signed, st)) == 1
    parse_datagram(rx, signed, st)  # replay
    parse_datagram(rx, _attitude(make_mav(1, 1)), st)  # unsigned
    parse_datagram(rx, _attitude(make_mav(1, 1, bytes(32))), st)  # another key
    assert (st.frames, st.replayed, st.unsigned, st.bad_signature) == (1, 1, 1, 3)


def test_logs_get_frames_without_signatures_and_never_setup_signing():
    signed = _attitude(make_mav(1, 1, KEY))
    stripped = loggable_frame(signed)
    assert len(stripped) == len(signed) - 13 and not stripped[2] & 0x01
    msg = m2.MAVLink(None).decode(bytearray(stripped))  # a valid unsigned frame (CRC recomputed)
    assert msg.get_type() == "ATTITUDE" and msg.roll == pytest.approx(0.1)
    unsigned = _attitude(make_mav(1, 1))
    assert loggable_frame(unsigned) == unsigned
    setup = pack(make_mav(255, 190), m2.MAVLink_setup_signing_message(1, 1, KEY, 123))
    assert loggable_frame(setup) is None
