"""`uav-sitl --firmware ardupilot` shows a MAVLink client what ArduCopter does. The oracles are ArduPilot's
own behaviour as read from its source (ArduCopter/GCS_MAVLink_Copter.cpp, mode_guided.cpp,
GCS_Common.cpp, AP_Arming.cpp; the numbers are written here, not taken from the personality) and
what real ArduCopter SITL 5a54d9a2 answered (docs/conformance/ardupilot-5a54d9a2.json). The server
runs in process, stepped by the test, with a plain pymavlink client on loopback.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from sitl_sim.firmware.ardupilot import motor_thrust, thrust_curve
from tests.sitl_sim.test_server import Rig

REAL = json.loads((Path(__file__).resolve().parents[2] / "docs/conformance/ardupilot-5a54d9a2.json").read_text())
GUIDED_NOGPS, LAND, STABILIZE, GUIDED = 20, 9, 0, 4


@pytest.fixture
def rig():
    r = Rig(model="paper", scenario="hover", firmware="ardupilot", ready_time=0.5)
    yield r
    r.close()


def _hb(msgs):
    return [m for m in msgs if m.get_type() == "HEARTBEAT"]


def _texts(msgs):
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


def _said(rig: Rig) -> list[str]:
    """Every STATUSTEXT the client has received (also those read while it waited for an ACK)."""
    rig.tick(1)
    return [t for _, t in rig.client.texts]


def _ready(rig: Rig) -> list:
    return rig.tick(60)  # 0.6 s: past ready_time


def _ask(rig: Rig, msg_id: int, hz: float = 100.0) -> int:
    rig.client.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
    rig.process()
    return rig.client.ack(m2.MAV_CMD_SET_MESSAGE_INTERVAL)


def test_heartbeat_is_arducopters_and_nothing_else_comes_unasked(rig):
    msgs = rig.tick(250)
    hb = _hb(msgs)
    assert hb and all(h.autopilot == m2.MAV_AUTOPILOT_ARDUPILOTMEGA and h.type == m2.MAV_TYPE_QUADROTOR for h in hb)
    assert hb[0].custom_mode == STABILIZE and hb[0].system_status == m2.MAV_STATE_BOOT  # as the real one at 0.94 s
    assert hb[-1].system_status == m2.MAV_STATE_STANDBY
    assert hb[0].base_mode == 81  # CUSTOM_MODE | STABILIZE | MANUAL_INPUT, disarmed (GCS_MAVLink_Copter::base_mode)
    kinds = {m.get_type() for m in msgs}
    assert kinds <= {"HEARTBEAT", "STATUSTEXT"}, kinds  # the real one: nothing but HEARTBEAT until asked
    assert REAL["steps"]["unasked_streams"] == {}


def test_streams_come_when_asked_and_local_position_only_once_ready(rig):
    assert _ask(rig, m2.MAVLINK_MSG_ID_ATTITUDE) == m2.MAV_RESULT_ACCEPTED
    assert _ask(rig, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == m2.MAV_RESULT_ACCEPTED
    early = rig.tick(20)
    assert sum(m.get_type() == "ATTITUDE" for m in early) >= 18
    assert not any(m.get_type() == "LOCAL_POSITION_NED" for m in early)  # no EKF origin yet
    late = rig.tick(60)  # 0.2 .. 0.8 s: ready at 0.5 s
    assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in late) >= 25
    # an id it has no message for, and an interval under 3 ms (SCHED_LOOP_RATE 400): DENIED, with ArduPilot's words
    assert _ask(rig, m2.MAVLINK_MSG_ID_GPS_RAW_INT) == m2.MAV_RESULT_DENIED
    assert _ask(rig, m2.MAVLINK_MSG_ID_ATTITUDE, 1000.0) == m2.MAV_RESULT_DENIED
    texts = _said(rig)
    assert any(t.startswith("No ap_message for mavlink id (24)") for t in texts), texts
    assert any("too fast" in t for t in texts), texts
    # 25 Hz is every 4th step
    assert _ask(rig, m2.MAVLINK_MSG_ID_ATTITUDE, 25.0) == m2.MAV_RESULT_ACCEPTED
    got = [m for m in rig.tick(40) if m.get_type() == "ATTITUDE"]
    assert 9 <= len(got) <= 11, len(got)


def test_request_data_stream_turns_groups_on_and_off_without_an_ack(rig):
    _ready(rig)
    rig.client.send(m2.MAVLink_request_data_stream_message(1, 1, m2.MAV_DATA_STREAM_EXTRA1, 50, 1))
    rig.client.send(m2.MAVLink_request_data_stream_message(1, 1, m2.MAV_DATA_STREAM_POSITION, 50, 1))
    msgs = rig.tick(40)
    assert not any(m.get_type() == "COMMAND_ACK" for m in msgs)
    n_att = sum(m.get_type() == "ATTITUDE" for m in msgs)
    n_pos = sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs)
    assert 18 <= n_att <= 21 and 18 <= n_pos <= 21, (n_att, n_pos)  # 50 Hz: every other 10-ms step
    rig.client.send(m2.MAVLink_request_data_stream_message(1, 1, m2.MAV_DATA_STREAM_ALL, 0, 0))
    rig.tick(1)
    assert not any(m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED") for m in rig.tick(20))


def test_arming_before_ready_fails_with_arducopters_words_then_succeeds(rig):
    rig.tick(5)
    rig.client.command(m2.MAV_CMD_DO_SET_MODE, 1, GUIDED_NOGPS, 0)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED  # disarmed: any mode may be entered
    rig.client.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_FAILED == \
        getattr(m2, "MAV_RESULT_" + REAL["steps"]["arm_before_ready"]["ack"])
    texts = _said(rig)
    assert any(t.startswith("Arm: ") for t in texts), texts  # "Arm: <reason>" on an attempt, CRITICAL
    _ready(rig)
    rig.client.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_ACCEPTED
    msgs = rig.tick(110)
    assert "Arming motors" in _said(rig)
    hb = _hb(msgs)
    assert hb[-1].base_mode == 209 and hb[-1].custom_mode == GUIDED_NOGPS  # armed, no position controller


def test_prearm_failures_are_reported_every_30_s_while_not_ready():
    rig = Rig(model="paper", scenario="hover", firmware="ardupilot", ready_time=40.0)
    try:
        for _ in range(3200):  # stepped without the client: nothing is streamed unasked, only heartbeats and texts
            rig.server.step()
        texts = [t for t in _said(rig) if t.startswith("PreArm: ")]
        assert len(texts) == 2, texts  # at 1 s (initialised) and 31 s (AP_Arming's PREARM_DISPLAY_PERIOD)
    finally:
        rig.close()


def _armed_guided_nogps(rig: Rig, guid_options: int) -> None:
    rig.client.send(m2.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", guid_options, m2.MAV_PARAM_TYPE_INT32))
    _ready(rig)
    pv = rig.client.last.get("PARAM_VALUE")
    assert pv and pv.param_type == m2.MAV_PARAM_TYPE_INT32 and pv.param_value == guid_options
    rig.client.command(m2.MAV_CMD_DO_SET_MODE, 1, GUIDED_NOGPS, 0)
    rig.client.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.tick(1)
    assert rig.server.commander.armed and rig.server.commander.offboard


def test_thrust_is_a_climb_rate_without_guid_options_bit_3(rig):
    # GCS_MAVLink_Copter: thrust 0.5 holds; above it climbs at (t - 0.5) * 2 * WPNAV_SPEED_UP (250 cm/s)
    _armed_guided_nogps(rig, 0)
    rig.tick(300, thrust=0.7)  # 1.0 m/s up
    vz = []
    for _ in range(50):
        rig.tick(1, thrust=0.7)
        vz.append(rig.server.state.velocity[2])
    assert np.mean(vz) == pytest.approx(1.0, abs=0.05)
    z = rig.server.state.position[2]
    rig.tick(300, thrust=0.5)
    assert abs(rig.server.state.velocity[2]) < 0.05 and rig.server.state.position[2] == pytest.approx(z, abs=0.5)


def test_thrust_is_thrust_with_guid_options_bit_3_and_angle_boost(rig):
    _armed_guided_nogps(rig, 8)
    v = rig.server.vehicle
    hover = v.body.mass * v.body.gravity / v.thrust_max
    rig.tick(100, thrust=hover + 0.1)
    assert rig.server.state.velocity[2] > 0.5  # thrust above hover: it accelerates upwards, no climb-rate limit
    # tilted 20 deg: ATC_ANGLE_BOOST divides the throttle by cos(tilt) (its thrust curve is linear in thrust)
    q = (math.cos(math.radians(10)), math.sin(math.radians(10)), 0.0, 0.0)
    rig.tick(30, thrust=hover, q=q)
    assert rig.server.state.thrust == pytest.approx(hover * v.thrust_max / math.cos(math.radians(20)), rel=0.02)


def test_the_thrust_curve_inverts_the_motors_own_so_thrust_is_linear():
    # AP_Motors: actuator = ((e-1) + sqrt((1-e)^2 + 4 e t)) / (2e); motors: thrust = (1-e) a + e a^2
    for e in (0.0, 0.3, 0.65):
        for t in np.linspace(0, 1, 11):
            a = ((e - 1) + math.sqrt((1 - e) ** 2 + 4 * e * t)) / (2 * e) if e else t
            assert thrust_curve(t, e) == pytest.approx(a, abs=1e-12)
            assert motor_thrust(a, e) == pytest.approx(t, abs=1e-12)


def test_setpoints_outside_guided_are_ignored_and_guid_timeout_levels_and_holds(rig):
    _ready(rig)
    rig.tick(20, thrust=0.9)  # STABILIZE: not taken
    assert rig.server.commander._target is None and rig.server.main.stats.setpoints_ignored >= 20
    _armed_guided_nogps(rig, 0)
    rig.tick(200, thrust=0.7)
    tilt = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)
    rig.tick(50, thrust=0.6, q=tilt)
    z = rig.server.state.position[2]
    rig.tick(700)  # silence: after GUID_TIMEOUT (3 s) level, climb rate zero; no mode change
    s = rig.server.state
    assert abs(s.euler[0]) < 0.02 and abs(s.euler[1]) < 0.02 and abs(s.velocity[2]) < 0.1
    assert rig.server.commander.mode_label == "GUIDED_NOGPS" and rig.server.commander.armed
    assert s.position[2] > z  # it held the climb up to the timeout, then the altitude
    assert REAL["steps"]["setpoint_loss"]["changes"] == []  # the real one: no mode change either


def test_land_descends_and_disarms_after_touchdown_and_disarm_in_the_air_fails(rig):
    _armed_guided_nogps(rig, 0)
    rig.tick(150, thrust=0.8)
    rig.client.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_FAILED  # not landed
    rig.client.command(m2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_NAV_LAND) == m2.MAV_RESULT_ACCEPTED
    for _ in range(1500):
        rig.tick(1)
        if not rig.server.commander.armed:
            break
    assert not rig.server.commander.armed and rig.server.state.on_ground
    assert rig.server.commander.mode_label == "LAND"


def test_an_unknown_mode_fails_and_guided_needs_a_position_once_armed(rig):
    rig.tick(5)
    rig.client.command(m2.MAV_CMD_DO_SET_MODE, 1, 99, 0)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_FAILED
    assert "No such mode 99" in _said(rig)
    rig.client.command(m2.MAV_CMD_DO_SET_MODE, 0, GUIDED_NOGPS, 0)  # no CUSTOM_MODE flag
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_DENIED
    rig.client.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)  # forced, before ready
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_ACCEPTED
    rig.client.command(m2.MAV_CMD_DO_SET_MODE, 1, GUIDED, 0)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_FAILED
    assert any("requires position" in t for t in _said(rig))
