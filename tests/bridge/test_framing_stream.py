"""A TCP stream cut anywhere gives the frames that were sent, in order (bridge.framing.parse_stream, as
the SITL's TCP server reads them). The oracle is the generator: the frames are packed here by stock
pymavlink, and garbage between them never starts a frame (it holds no magic byte)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m2

from bridge.framing import FrameStats, make_mav, parse_stream


def _frames(n: int) -> list[bytes]:
    mav = m2.MAVLink(None, 245, 191)
    out = []
    for i in range(n):
        msg = (m2.MAVLink_set_attitude_target_message(i, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5) if i % 2 else
               m2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        out.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    return out


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 8), cuts=st.lists(st.integers(1, 40), max_size=30),
       garbage=st.lists(st.binary(max_size=6).filter(lambda b: 0xFD not in b and 0xFE not in b), max_size=8))
def test_a_stream_cut_anywhere_gives_every_frame_in_order(n, cuts, garbage):
    frames = _frames(n)
    data = b"".join(f + (garbage[i] if i < len(garbage) else b"") for i, f in enumerate(frames))
    rx, st_, got, at = make_mav(1, 1), FrameStats(), [], 0
    rest = b""
    for c in [*cuts, len(data)]:  # reads of these sizes, the rest in one
        chunk, at = data[at: at + c], at + c
        msgs, rest = parse_stream(rx, rest + chunk, st_)
        got += [bytes(m.get_msgbuf()) for m in msgs]
        if at >= len(data):
            break
    assert got == frames and rest == b""
    assert st_.garbage_bytes == sum(len(g) for g in garbage[:n]) and st_.bad_crc == 0
