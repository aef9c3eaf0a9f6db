"""The log's one-step JSON records against JSON built the general way: for every message of a control
period and any field values, the record of its frame is json's encoding of pymavlink's decoded fields
(then ``_sys``, ``_comp``), byte for byte; the tick's four records are json's encoding of the fields
SPEC §9 lists; the v estimate's, of its four. Non-finite values are left to the general path. The
writer's per-period disturbance estimate equals :func:`controller.learning.irl.lumped_disturbance`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import hot_frames, log_json
from bridge.framing import make_mav
from controller import frames
from controller.games import NominalModel, attitude_game, position_game
from controller.learning.irl import IntervalDisturbance, lumped_disturbance
from sitl_sim.vehicle import load_vehicle
from tests.bridge.test_hot_frames import _message


def _dumps(obj) -> bytes:  # noqa: ANN001 - json's own encoding, as the log's general path writes it
    return json.dumps(obj, separators=(",", ":")).encode()


def _finite(v) -> bool:  # noqa: ANN001
    return all(math.isfinite(x) for x in (v if isinstance(v, list) else [v]))


@pytest.mark.parametrize("cls", hot_frames.HOT, ids=lambda c: c.msgname)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), sysid=st.integers(1, 255), compid=st.integers(0, 255))
def test_a_frames_record_is_jsons_encoding_of_pymavlinks_fields(cls, data, sysid, compid):  # noqa: ANN001
    msg = data.draw(_message(cls))
    raw = msg.pack(make_mav(sysid, compid))  # pymavlink's frame
    back = make_mav(9, 9).decode(bytearray(raw))  # and pymavlink's fields of it
    fields = {k: getattr(back, k) for k in back.get_fieldnames()}
    got = log_json.frame(raw)
    if not all(_finite(v) for v in fields.values()):
        assert got is None  # NaN and ±inf: the general path writes them (as null)
        return
    assert got == (cls.msgname, _dumps({**fields, "_sys": sysid, "_comp": compid}))


def test_other_frames_are_left_to_the_general_path():
    from pymavlink.dialects.v10 import common as m1
    from pymavlink.dialects.v20 import common as m2

    assert log_json.frame(m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(make_mav(1, 1))) is None
    fields = (10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    v2 = m2.MAVLink_attitude_message(*fields).pack(make_mav(1, 1))
    assert log_json.frame(v2) is not None
    assert log_json.frame(m1.MAVLink_attitude_message(*fields).pack(m1.MAVLink(None, 1, 1))) is None  # MAVLink 1
    flagged = bytearray(v2)
    flagged[2] = 1  # the signed flag (a logged frame's signature is stripped): not formatted here
    assert log_json.frame(bytes(flagged)) is None


_FLOAT = st.floats(width=64, allow_nan=False, allow_infinity=False)


def _tick_oracle(v: list[float], now: int) -> tuple[bytes, ...]:
    """The four records of a packed tick, from SPEC §9's fields, with json."""
    stamp = {"sec": now // 1_000_000_000, "nsec": now % 1_000_000_000}
    pos, q, e = v[32:35], v[35:39], v[39:42]
    tick = {"t": v[0], "time_boot_ms": int(v[1]), "ref_pos": v[3:6], "ref_vel": v[6:9], "xi1": v[9:15],
            "xi2": v[15:21], "u1": v[21:24], "u2": v[24:27], "thrust": v[2], "attitude_ref": v[27:30],
            "learned": [bool(v[30]), bool(v[31])], "position": pos, "euler": e if _finite(e) else None}
    xyz = dict(zip("xyz", pos))
    quat = {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}
    tf = {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "base_link", "translation": xyz,
          "rotation": quat}
    vehicle = {"timestamp": stamp, "frame_id": "world", "pose": {"position": xyz, "orientation": quat}}
    qr = frames.euler_to_quaternion(np.array(v[27:30]))
    reference = {"timestamp": stamp, "frame_id": "world",
                 "pose": {"position": dict(zip("xyz", v[3:6])), "orientation": dict(zip("wxyz", map(float, qr)))}}
    return tuple(_dumps(r) for r in (tick, tf, vehicle, reference))


@settings(max_examples=300, deadline=None)
@given(head=st.lists(_FLOAT, min_size=39, max_size=39), euler=st.lists(st.floats(width=64), min_size=3, max_size=3),
       flags=st.tuples(st.booleans(), st.booleans()), ms=st.integers(0, 2**32 - 1), now=st.integers(0, 2**63 - 1))
def test_a_ticks_records_are_jsons_encoding_of_its_fields(head, euler, flags, ms, now):  # noqa: ANN001
    v = head[:]
    v[1] = float(ms)
    v[30], v[31] = float(flags[0]), float(flags[1])
    v[27:30] = [x % 6.0 for x in v[27:30]]  # attitude angles: radians (their quaternion must be finite)
    v += euler
    got = log_json.tick(v, now)
    if got is None:  # only where a sum of finite values overflowed: the general path then
        assert not math.isfinite(sum(v[:39]))
        return
    assert got == _tick_oracle(v, now)


def test_a_tick_with_a_non_finite_value_is_left_to_the_general_path():
    v = [0.5] * log_json.TICK_VALUES
    assert log_json.tick(v, 7) is not None
    for k in (0, 9, 38):
        w = v[:]
        w[k] = math.nan
        assert log_json.tick(w, 7) is None
    w = v[:]
    w[40] = math.nan  # the Euler angles alone: null, in one step
    assert json.loads(log_json.tick(w, 7)[0])["euler"] is None


@settings(max_examples=200, deadline=None)
@given(t0=_FLOAT, t1=_FLOAT, v1=st.lists(st.floats(width=64), min_size=3, max_size=3),
       v2=st.lists(_FLOAT, min_size=3, max_size=3))
def test_a_v_estimates_record_is_jsons_encoding(t0, t1, v1, v2):  # noqa: ANN001
    got = log_json.v_estimate(t0, t1, v1, v2)
    if not _finite(v1):
        assert got is None
    elif got is not None:
        assert got == _dumps({"t0": t0, "t1": t1, "v1": v1, "v2": v2})


@pytest.mark.parametrize("make", [position_game, attitude_game])
def test_the_per_period_estimate_is_lumped_disturbance(make):  # noqa: ANN001
    game = make(NominalModel.from_vehicle(load_vehicle()))
    est = IntervalDisturbance(game)
    rng = np.random.default_rng(3)
    for _ in range(500):
        t0 = rng.uniform(0, 150)
        t1 = t0 + rng.uniform(0.001, 0.02)
        xi0, xi1, u = rng.normal(size=6), rng.normal(size=6), rng.normal(size=3)
        want = lumped_disturbance(np.array([t0, t1]), np.array([xi0, xi1]), u[None], game)[0]
        np.testing.assert_allclose(est(t0, t1, xi0, xi1, u), want, rtol=1e-14, atol=1e-14)


def test_a_tick_packed_by_the_companion_reads_back_as_its_fields(tmp_path):
    """ProcessFlightLog.tick's bytes through the writer's path (mcap_log._write_item) into a log, and back:
    every field as it was given (the Euler angles null where none were given)."""
    from types import SimpleNamespace as NS

    from mcap.reader import make_reader

    from bridge import mcap_log

    items = []
    packer = mcap_log.ProcessFlightLog.__new__(mcap_log.ProcessFlightLog)  # its packing alone: no writer process
    packer.closed, packer._put, packer._flush = False, items.append, lambda: None
    rng = np.random.default_rng(5)
    given = []
    for k in range(20):
        r = NS(pos=rng.normal(size=3), vel=rng.normal(size=3))
        out = NS(t=0.01 * k, thrust=float(rng.uniform(5, 30)), reference=r, xi1=rng.normal(size=6),
                 xi2=rng.normal(size=6), u1=rng.normal(size=3), u2=rng.normal(size=3),
                 attitude_ref=rng.normal(size=3), learned=(k > 10, k > 15))
        pos, q, e = rng.normal(size=3), rng.normal(size=4), None if k % 4 == 0 else rng.normal(size=3)
        packer.tick(out, 10 * k, pos, q, e)
        given.append((out, pos, e))
    log = mcap_log.FlightLog(tmp_path / "t.mcap", {}, None, threaded=False)
    prev = None
    for item in items:
        prev = mcap_log._write_item(log, None, prev, item)
    log.close()
    with open(tmp_path / "t.mcap", "rb") as fh:
        got = [json.loads(m.data) for _, ch, m in make_reader(fh).iter_messages() if ch.topic == "/controller/tick"]
    assert len(got) == len(given)
    for rec, (out, pos, e) in zip(got, given):
        assert rec["t"] == out.t and rec["thrust"] == out.thrust and rec["learned"] == list(out.learned)
        for name, want in (("ref_pos", out.reference.pos), ("ref_vel", out.reference.vel), ("xi1", out.xi1),
                           ("xi2", out.xi2), ("u1", out.u1), ("u2", out.u2), ("attitude_ref", out.attitude_ref),
                           ("position", pos)):
            assert rec[name] == want.tolist(), name
        assert rec["euler"] == (None if e is None else e.tolist())
