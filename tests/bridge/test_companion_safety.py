"""The companion's two safety paths, driven and read back frame by frame: a controller output that is
not finite never reaches the vehicle (a level, hover-thrust command goes instead, yaw kept), and
telemetry that stops is answered by a held level command until it returns.

The expected commands are built here from the telemetry sent and the vehicle's hover parameter (the
oracle), not by the companion's own helpers."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as m2

from bridge.companion import Phase
from tests.bridge.test_fuzz_companion import PARAMS, Rig, wire

YAW_NED = 0.7  # [rad] the heading the vehicle reports (NED/FRD): any safe command must keep it


def _flying_rig() -> Rig:
    rig = Rig()
    rig.connect()
    rig.drive_to(Phase.FLY)
    return rig


def _tick(rig: Rig, roll: float = 0.2, pitch: float = -0.1) -> None:
    """One telemetry sample (a tilted vehicle heading YAW_NED), then whatever the companion sends."""
    rig.ms += 10
    rig.comp._handle(wire(m2.MAVLink_attitude_message(rig.ms, roll, pitch, YAW_NED, 0.0, 0.0, 0.0)))
    rig.handle(wire(m2.MAVLink_local_position_ned_message(rig.ms, 0.5, -0.3, -2.0, 0.1, 0.0, 0.0)))


def _sent_since(rig: Rig, k: int) -> list:
    return rig.link.sent[k:]


def _level_with_yaw(q) -> bool:  # noqa: ANN001
    """q (w, x, y, z; NED/FRD) is level and heads YAW_NED (float32 on the wire)."""
    want = np.array([math.cos(YAW_NED / 2), 0.0, 0.0, math.sin(YAW_NED / 2)])
    q = np.asarray(q, dtype=float)
    return bool(np.allclose(q, want, atol=1e-6) or np.allclose(q, -want, atol=1e-6))


def _hover() -> float:
    return float(np.float32(PARAMS["MPC_THR_HOVER"]))


def test_a_controller_output_that_is_not_finite_is_replaced_by_a_level_hover_command_with_the_yaw_kept():
    rig = _flying_rig()
    _tick(rig)
    assert rig.comp.unsafe_outputs == 0
    real_command = rig.comp.ctrl.command  # (the companion sends between command() and learn())
    rig.comp.ctrl.command = lambda tel: dataclasses.replace(real_command(tel), thrust=math.nan)
    k = len(rig.link.sent)
    _tick(rig)
    sent = _sent_since(rig, k)
    assert rig.comp.unsafe_outputs == 1
    # exactly one setpoint went, and it is the neutral one: level, the reported yaw, hover thrust,
    # attitude only (no actuator controls: the torque path is not fed from a broken output)
    assert [m.get_msgId() for m in sent] == [m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET], sent
    sp = sent[0]
    assert _level_with_yaw(sp.q), sp.q
    assert sp.thrust == _hover() and sp.time_boot_ms == rig.ms
    assert sp.type_mask == 0b00000111  # body rates ignored, attitude and thrust used
    # the next finite output flies again; the counter counts episodes of ticks, not messages
    rig.comp.ctrl.command = real_command
    k = len(rig.link.sent)
    _tick(rig)
    assert rig.comp.unsafe_outputs == 1
    assert any(m.get_msgId() == m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET and m.thrust != _hover()
               for m in _sent_since(rig, k))


def test_stale_telemetry_holds_a_level_hover_command_and_pauses_the_controller_until_it_returns():
    rig = _flying_rig()
    _tick(rig)
    calls = []
    real_command = rig.comp.ctrl.command
    rig.comp.ctrl.command = lambda tel: calls.append(tel.t) or real_command(tel)
    last = rig.ms
    later = time.monotonic() + 2 * rig.comp.cfg.telemetry_timeout  # no sample for twice the timeout
    k = len(rig.link.sent)
    for j in range(3):
        rig.comp._maybe_tick(later + 0.01 * j)
    sent = _sent_since(rig, k)
    assert rig.comp.telemetry_timeouts == 1 and rig.comp._safe
    assert len(sent) == 3 and all(m.get_msgId() == m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET for m in sent)
    for sp in sent:  # level (not the reported 0.2 rad roll), the last yaw, hover thrust, the last stamp
        assert _level_with_yaw(sp.q) and sp.thrust == _hover() and sp.time_boot_ms == last
    assert calls == []  # neither the controller nor its learners saw anything while it was stale
    _tick(rig)  # telemetry is back: the controller flies the next sample
    assert not rig.comp._safe and len(calls) == 1 and rig.comp.telemetry_timeouts == 1


def test_a_lost_arm_ack_is_answered_by_the_heartbeat_and_the_clock_starts_at_the_arm_command():
    from bridge.companion import Phase as P
    from tests.bridge.test_fuzz_companion import vehicle_heartbeat

    rig = Rig()
    rig.connect()
    rig.drive_to(P.ARM)
    while rig.pending() != m2.MAV_CMD_COMPONENT_ARM_DISARM:
        rig.clean_tick()
    armed_at = rig.comp._arm_stamp
    for _ in range(30):  # the ACK never comes; 0.3 s of telemetry go by
        rig.clean_tick()
    assert rig.comp.phase is P.ARM
    rig.handle(vehicle_heartbeat(armed=True, main_mode=6, sub=0))  # armed, in offboard
    assert rig.comp.phase is P.FLY and rig.comp._t0_ms == armed_at and rig.comp.ticks == 1
    assert rig.comp.record.t[0] == (rig.ms - armed_at) / 1000.0 == 0.3  # the controller flies the present
    rig.handle(vehicle_heartbeat(armed=True, main_mode=6, sub=0))  # later heartbeats change nothing
    assert rig.comp.ticks == 1 and rig.comp._t0_ms == armed_at


def test_a_tick_needs_a_new_sample_of_both_messages_not_one_of_either():
    # PX4 sends ATTITUDE and LOCAL_POSITION_NED at their own instants: ticking on each would fly every
    # other tick on a stale sample and make the periods uneven (its learner dropped every window)
    rig = _flying_rig()
    ticks0 = rig.comp.ticks
    for k in range(50):
        rig.ms += 10
        rig.handle(wire(m2.MAVLink_attitude_message(rig.ms, 0.0, 0.0, YAW_NED, 0.0, 0.0, 0.0)))
        rig.handle(wire(m2.MAVLink_local_position_ned_message(rig.ms + 4, 0.5, -0.3, -2.0, 0.0, 0.0, 0.0)))
        if k == 10:  # a repeated position: the next attitude alone is no tick
            rig.ms += 10
            rig.handle(wire(m2.MAVLink_attitude_message(rig.ms, 0.0, 0.0, YAW_NED, 0.0, 0.0, 0.0)))
    assert rig.comp.ticks - ticks0 == 50  # one tick per pair, at the later stamp (+4 ms)
    assert np.allclose(np.diff(rig.comp.record.t[-38:]), 0.01)  # even periods
