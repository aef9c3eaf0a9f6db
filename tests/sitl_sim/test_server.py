"""The SITL server in process, stepped by the test, with a plain pymavlink client on loopback.

Telemetry is checked against the truth with formulas written here (not the project's frames
module); input robustness, the offboard rules, lockstep, signing and filtering are checked through
the real UDP path.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m2

from sitl_sim.firmware.px4 import FlightMode
from sitl_sim.plant import ActuatorMode
from sitl_sim.server import SitlConfig, SitlServer, process_alive
from tests.mavclient import Client, free_port
from tests.waiting import wait_until

G = 9.8


class Rig:
    """A server bound to a free port and a client; ``tick`` = client's datagrams processed + one step."""

    def __init__(self, **kw):
        # the client's socket is bound first: a port only chosen free could be given to the server as well
        self.client = Client(0, 0, key=kw.get("signing_key"))
        cfg = SitlConfig(local=("127.0.0.1", 0), remote=("127.0.0.1", self.client.port), **kw)
        self.server = SitlServer(cfg)
        self.client.vehicle = ("127.0.0.1", self.server.main.local[1])

    def process(self):
        time.sleep(0.002)
        self.server._poll()

    def tick(self, n: int = 1, thrust: float | None = None, q=(1.0, 0.0, 0.0, 0.0)):
        """n steps; the client reads after each (a UDP buffer holds only a few hundred datagrams)."""
        out = []
        for _ in range(n):
            if thrust is not None:
                self.client.attitude(self.server.t_ms, thrust, q)
            self.process()
            self.server.step()
            out.extend(self.client.recv(0.0))
        return out + self.client.recv(0.01)

    def to_offboard_armed(self, thrust: float = 0.5):
        self.tick(120, thrust=thrust)
        self.client.command(m2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        self.client.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.tick(1, thrust=thrust)
        assert self.server.commander.mode is FlightMode.OFFBOARD and self.server.commander.armed

    def close(self):
        self.client.close()
        self.server.close()


@pytest.fixture
def rig_factory():
    rigs = []

    def make(**kw):
        rigs.append(Rig(**kw))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def _R(phi, th, psi):
    """ZYX rotation written out here, independently of controller.frames."""
    cx, sx, cy, sy, cz, sz = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_telemetry_matches_truth_in_both_frames(rig_factory):
    rig = rig_factory(model="paper", scenario="hover")
    for mid in (m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
        rig.server.firmware.streams.set_interval(mid, 10000)  # every step, as a companion asks
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = np.concatenate(
            [rng.uniform(-5, 5, 6), rng.uniform(-1.2, 1.2, 2), rng.uniform(-3, 3, 1), rng.uniform(-1, 1, 3)]
        )
        x[2] = abs(x[2]) + 1.0
        rig.server.plant.x[:] = x
        acc = rng.uniform(-3, 3, 3)
        rig.server.plant.aux[0:3] = acc
        rig.server.plant.aux[3] = 0.0
        rig.server._state = rig.server.plant.state()
        rig.server._send_telemetry()
        msgs = {m.get_type(): m for m in rig.client.recv(0.2)}
        phi, th, psi = x[6:9]
        # position / velocity: north = y, east = x, down = -z (a climb is negative NED z)
        lp = msgs["LOCAL_POSITION_NED"]
        assert [lp.x, lp.y, lp.z] == pytest.approx([x[1], x[0], -x[2]], abs=1e-5)
        assert [lp.vx, lp.vy, lp.vz] == pytest.approx([x[4], x[3], -x[5]], abs=1e-5)
        assert lp.time_boot_ms == rig.server.t_ms
        # attitude: roll = phi, pitch = -theta, yaw_NED = pi/2 - yaw_ENU
        att = msgs["ATTITUDE"]
        assert att.roll == pytest.approx(phi, abs=1e-5)
        assert att.pitch == pytest.approx(-th, abs=1e-5)
        assert _wrap(att.yaw - (math.pi / 2 - psi)) == pytest.approx(0.0, abs=1e-5)
        # body rates (FRD) from Euler rates: omega_FLU = W deul, then FRD = (p, -q, -r)
        dphi, dth, dpsi = x[9:12]
        p = dphi - math.sin(th) * dpsi
        q = math.cos(phi) * dth + math.sin(phi) * math.cos(th) * dpsi
        r = -math.sin(phi) * dth + math.cos(phi) * math.cos(th) * dpsi
        assert [att.rollspeed, att.pitchspeed, att.yawspeed] == pytest.approx([p, -q, -r], abs=1e-5)
        # quaternion: the same attitude as ATTITUDE's Euler angles in NED/FRD
        aq = msgs["ATTITUDE_QUATERNION"]
        w, qx, qy, qz = aq.q1, aq.q2, aq.q3, aq.q4
        R_ned = np.array(
            [
                [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - w * qz), 2 * (qx * qz + w * qy)],
                [2 * (qx * qy + w * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - w * qx)],
                [2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy)],
            ]
        )
        T = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
        Tb = np.diag([1, -1, -1])
        assert R_ned == pytest.approx(T @ _R(phi, th, psi) @ Tb, abs=1e-5)
        assert R_ned == pytest.approx(_R(att.roll, att.pitch, att.yaw), abs=1e-5)
        # IMU: specific force R^T (a + g e_z) in FRD, gyro = body rates FRD
        imu = msgs["HIGHRES_IMU"]
        f_flu = _R(phi, th, psi).T @ (acc + np.array([0, 0, G]))
        assert [imu.xacc, imu.yacc, imu.zacc] == pytest.approx([f_flu[0], -f_flu[1], -f_flu[2]], abs=1e-4)
        assert [imu.xgyro, imu.ygyro, imu.zgyro] == pytest.approx([p, -q, -r], abs=1e-5)


def test_at_rest_on_the_ground_the_imu_reads_minus_g_down(rig_factory):
    rig = rig_factory(model="rigid", scenario="hover")
    msgs = {m.get_type(): m for m in rig.tick(5)}
    assert msgs["HIGHRES_IMU"].zacc == pytest.approx(-G, abs=1e-6)
    assert "EXTENDED_SYS_STATE" in msgs  # sent with every heartbeat, the first one at once
    assert msgs["EXTENDED_SYS_STATE"].landed_state == m2.MAV_LANDED_STATE_ON_GROUND


def test_attitude_setpoint_is_tracked_by_the_vehicle_loops(rig_factory):
    """SET_ATTITUDE_TARGET (NED/FRD) -> ENU/FLU -> rate loop -> the same attitude comes back in ATTITUDE."""
    rig = rig_factory(model="rigid", scenario="hover")
    hover = rig.server.vehicle.hover_thrust
    rig.to_offboard_armed(thrust=hover * 1.3)
    rig.tick(150, thrust=hover * 1.3)  # climb off the ground
    roll, pitch, yaw = 0.15, -0.1, 0.6  # NED/FRD Euler
    cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                              math.cos(yaw / 2), math.sin(yaw / 2))
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    rig.tick(300, thrust=hover / (math.cos(roll) * math.cos(pitch)), q=q)
    att = rig.client.last["ATTITUDE"]
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((roll, pitch, yaw), abs=0.01)


def test_climb_is_negative_ned_z(rig_factory):
    rig = rig_factory(model="rigid", scenario="hover")
    rig.to_offboard_armed(thrust=0.7)
    rig.tick(100, thrust=0.7)
    lp = rig.client.last["LOCAL_POSITION_NED"]
    assert lp.z < -0.5 and lp.vz < 0 and rig.server.state.position[2] > 0.5


def test_offboard_needs_a_stream_for_one_second_and_arming_works_both_ways(rig_factory):
    rig = rig_factory(model="paper", scenario="paper")
    c = rig.client
    # disarmed, PX4 takes OFFBOARD without a stream (its SITL answered ACCEPTED, main mode 6), but will not arm
    c.command(m2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    rig.process()
    assert c.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED
    assert rig.server.commander.mode is FlightMode.OFFBOARD
    c.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.process()
    assert c.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_TEMPORARILY_REJECTED
    rig.tick(60, thrust=0.5)
    c.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.process()
    assert c.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_TEMPORARILY_REJECTED  # only 0.6 s so far
    # back to HOLD; arm there: the paper scenario stays frozen until armed *and* OFFBOARD
    c.command(m2.MAV_CMD_DO_SET_MODE, 1, 4, 3)
    rig.process()
    assert c.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED
    c.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rig.process()
    assert c.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_ACCEPTED
    rig.tick(50, thrust=0.5)
    assert rig.server.state.position == pytest.approx([2.5, 2.5, 0.0])
    assert rig.server.state.euler == pytest.approx([1.0, 1.0, 1.0])
    assert rig.server.commander.scenario_started_at is None
    c.command(m2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    rig.process()
    assert c.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED
    t_start = rig.server.commander.scenario_started_at
    assert t_start == pytest.approx(rig.server.t)
    rig.tick(10, thrust=0.5)
    assert rig.server.scenario_time == pytest.approx(0.1)
    assert not np.allclose(rig.server.state.euler, [1.0, 1.0, 1.0])
    assert any("Mode: OFFBOARD" in text for _, text in c.texts)


def test_arm_then_offboard_order_also_starts_the_clock_and_gap_resets_the_stream(rig_factory):
    rig = rig_factory(model="paper", scenario="paper")
    rig.client.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # armed in HOLD: OFFBOARD now needs the stream
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_ACCEPTED
    rig.tick(60, thrust=0.5)
    rig.tick(60)  # 0.6 s without setpoints: the stream starts over
    rig.tick(60, thrust=0.5)
    rig.client.command(m2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_TEMPORARILY_REJECTED
    rig.tick(50, thrust=0.5)
    rig.to_offboard_armed()
    assert rig.server.commander.scenario_started_at is not None


def test_unused_command_params_may_be_nan_but_used_ones_may_not(rig_factory):
    rig = rig_factory(model="paper", scenario="hover")
    c = rig.client
    c.command(m2.MAV_CMD_DO_SET_MODE, 1, 4, 3)  # AUTO.LOITER, params 4-7 NaN
    rig.process()
    assert c.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED
    c.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
    rig.process()
    assert c.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) == m2.MAV_RESULT_DENIED
    assert not rig.server.commander.armed
    c.command(m2.MAV_CMD_DO_SET_MODE, 1, 7, 0)  # STABILIZED: needs RC, not here
    rig.process()
    assert c.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_UNSUPPORTED
    c.command(m2.MAV_CMD_DO_SET_HOME, 1)
    rig.process()
    assert c.ack(m2.MAV_CMD_DO_SET_HOME) == m2.MAV_RESULT_UNSUPPORTED


def test_invalid_setpoints_are_rejected_counted_and_never_applied(rig_factory):
    rig = rig_factory(model="paper", scenario="hover")
    c = rig.client
    nan = float("nan")
    c.attitude(0, nan)
    c.attitude(0, 1.5)
    c.attitude(0, 0.5, q=(nan, 0, 0, 0))
    c.attitude(0, 0.5, q=(0, 0, 0, 0))
    c.send(m2.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], float("inf"), 0, 0, 0.5))
    c.send(m2.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [nan, 0, 0, 0.5, 0, 0, 0, 0]))
    c.send(m2.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [2.0, 0, 0, 0.5, 0, 0, 0, 0]))
    rig.process()
    stats = rig.server.main.stats
    assert stats.rejected_fields == 7
    assert rig.server.commander._last_attitude is None and rig.server.commander._last_actuator is None
    assert rig.server._step_ready  # stamped for this step: it answers the lockstep step, but is not applied


def test_commands_for_other_systems_and_disallowed_senders_are_ignored(rig_factory):
    rig = rig_factory(model="paper", scenario="hover", allow_sysids=(245,))
    c = rig.client
    c.attitude(0, 0.5, target=9)
    c.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=9)
    rig.process()
    assert rig.server.main.stats.not_for_us == 2 and not rig.server.commander.armed
    c.attitude(0, 0.5, target=0)  # broadcast target: obeyed
    rig.process()
    assert rig.server.commander._last_attitude is not None
    other = Client(0, rig.server.main.local[1], sysid=77)
    try:
        other.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        rig.process()
        assert rig.server.main.stats.disallowed_sender == 1 and not rig.server.commander.armed
        assert rig.server.main.peer != other.sock.getsockname()  # and it is not sent our telemetry
    finally:
        other.close()


def test_each_datagram_is_parsed_on_its_own(rig_factory):
    rig = rig_factory(model="paper", scenario="hover")
    link = rig.server.main
    mav = m2.MAVLink(None, 245, 191)
    frame = m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0).pack(mav)
    bad_crc = bytearray(frame)
    bad_crc[-1] ^= 0xFF
    truncated = frame[: len(frame) // 2]
    assert len(link.parse_datagram(b"\xfd\x30" + bytes(20))) == 0  # header that promises more than is there
    assert len(link.parse_datagram(truncated)) == 0
    assert len(link.parse_datagram(truncated + frame)) == 1  # a truncated frame does not swallow the next
    assert len(link.parse_datagram(bytes(bad_crc) + frame)) == 1
    assert len(link.parse_datagram(b"\x00garbage\xfe\xfd" + frame + frame)) == 2
    assert link.stats.bad_crc >= 1 and link.stats.garbage_bytes > 0
    # live: a garbage datagram, then a valid one, is answered
    rig.client.send_raw(b"\xfd\xff\x00" + bytes(40))
    rig.client.send_raw(truncated)
    rig.client.command(m2.MAV_CMD_DO_SET_MODE, 1, 4, 3)
    rig.process()
    assert rig.client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED


@settings(max_examples=300, deadline=None)
@given(garbage=st.binary(max_size=300))
def test_random_bytes_never_raise_and_a_trailing_valid_frame_is_found(garbage):
    server = _shared_server()
    mav = m2.MAVLink(None, 245, 191)
    frame = m2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    server.main.parse_datagram(garbage)
    msgs = server.main.parse_datagram(garbage + frame)
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 245 for m in msgs)


_SERVER: list[SitlServer] = []


def _shared_server() -> SitlServer:
    if not _SERVER:
        _SERVER.append(SitlServer(SitlConfig(local=("127.0.0.1", 0), remote=("127.0.0.1", free_port()))))
    return _SERVER[0]


def teardown_module(module):
    for s in _SERVER:
        s.close()


def test_signing_rejects_unsigned_and_wrongly_signed(rig_factory):
    key = bytes(range(32))
    rig = rig_factory(model="paper", scenario="hover", signing_key=key)
    signed_client = rig.client
    unsigned = Client(0, rig.server.main.local[1])
    wrong = Client(0, rig.server.main.local[1], key=bytes(32))
    try:
        for cl in (unsigned, wrong):
            cl.command(m2.MAV_CMD_DO_SET_MODE, 1, 4, 6)
        rig.process()
        assert rig.server.main.stats.bad_signature == 2
        assert rig.server.commander.mode is FlightMode.AUTO_LOITER
        signed_client.command(m2.MAV_CMD_DO_SET_MODE, 1, 4, 6)
        rig.process()
        assert signed_client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED
        assert rig.server.commander.mode is FlightMode.AUTO_LAND
    finally:
        unsigned.close()
        wrong.close()


def test_lockstep_steps_on_the_setpoint_stamped_for_the_current_step(rig_factory):
    rig = rig_factory(model="paper", scenario="hover", lockstep=True)
    rig.tick(3)
    rig.client.attitude(rig.server.t_ms - 10, 0.5)  # stale: for the previous step
    rig.process()
    assert not rig.server._step_ready
    rig.client.attitude(rig.server.t_ms, 0.5)
    rig.process()
    assert rig.server._step_ready


def test_lockstep_without_a_controller_free_runs_after_the_timeout(rig_factory):
    rig = rig_factory(model="paper", scenario="hover", lockstep=True, lockstep_timeout=0.1)
    th = threading.Thread(target=rig.server.run)
    th.start()
    try:
        wait_until(lambda: rig.server.free_steps >= 20, "the vehicle free-ran 20 steps")
    finally:
        rig.server.stop("test")
        th.join(5)
    s = rig.server.summary()
    assert s.lockstep_timeouts == 1 and s.free_steps >= 20 and s.sim_time >= 0.2


def _run_waiting(rig) -> tuple[threading.Thread, int]:
    """The rig's server looping in lockstep on a thread, armed in offboard with no setpoint coming; and
    the steps it had made before."""
    rig.to_offboard_armed()
    steps = rig.server.steps
    th = threading.Thread(target=rig.server.run)
    th.start()
    return th, steps


def test_lockstep_waits_for_a_slow_companion_while_its_process_lives(rig_factory):
    # the companion is this test's process: it lives, and sends nothing for 10 lockstep timeouts and more
    rig = rig_factory(model="paper", scenario="paper", lockstep=True, lockstep_timeout=0.05, companion_pid=os.getpid())
    th, steps = _run_waiting(rig)
    try:
        wait_until(lambda: rig.server.companion_waits_s >= 0.5 or rig.server.free_steps,
                   "the vehicle waited 0.5 s for its companion (or free-ran)")
        assert rig.server.free_steps == 0 and rig.server.lockstep_timeouts == 0 and rig.server.steps == steps
        rig.client.attitude(rig.server.t_ms, 0.5)  # the late setpoint: the vehicle steps on it at once
        wait_until(lambda: rig.server.steps > steps, "the vehicle stepped on the late setpoint")
    finally:
        rig.server.stop("test")
        th.join(5)
    assert rig.server.free_steps == 0 and rig.server.commander.mode is FlightMode.OFFBOARD


def test_lockstep_free_runs_once_the_companion_has_ended(rig_factory, capfd):
    ended = subprocess.Popen([sys.executable, "-c", "pass"])
    ended.wait()
    rig = rig_factory(model="paper", scenario="paper", lockstep=True, lockstep_timeout=0.05, companion_pid=ended.pid)
    th, _ = _run_waiting(rig)
    try:
        wait_until(lambda: rig.server.free_steps >= 10, "the vehicle free-ran 10 steps")
    finally:
        rig.server.stop("test")
        th.join(5)
    assert rig.server.lockstep_timeouts == 1 and rig.server.companion_waits_s == 0.0
    assert f"the companion (pid {ended.pid}) has ended" in capfd.readouterr().err


def test_lockstep_without_a_pid_waits_while_the_companion_is_heard_and_free_runs_after_its_silence(rig_factory, capfd):
    rig = rig_factory(model="paper", scenario="paper", lockstep=True, lockstep_timeout=0.05, companion_timeout=3.0)
    th, steps = _run_waiting(rig)
    beating = threading.Event()
    beating.set()

    def heartbeats() -> None:  # the companion lives: its heartbeat, no setpoint
        while beating.is_set():
            rig.client.send(m2.MAVLink_heartbeat_message(m2.MAV_TYPE_ONBOARD_CONTROLLER, m2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
            time.sleep(0.05)

    hb = threading.Thread(target=heartbeats)
    hb.start()
    try:
        wait_until(lambda: rig.server.companion_waits_s >= 1.0 or rig.server.free_steps,
                   "the vehicle waited 1 s for a companion it hears (or free-ran)")
        assert rig.server.free_steps == 0 and rig.server.steps == steps
        beating.clear()
        hb.join()
        wait_until(lambda: rig.server.free_steps >= 10, "the vehicle free-ran 10 steps after the companion fell silent")
    finally:
        beating.clear()
        rig.server.stop("test")
        th.join(5)
    assert rig.server.flying_free_steps >= 10
    assert "nothing from the companion for 3 s of wall time" in capfd.readouterr().err


def test_a_zombie_companion_has_ended():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOWAIT)  # exited, not reaped: a zombie
    try:
        assert not process_alive(proc.pid)
    finally:
        proc.wait()
    assert process_alive(os.getpid()) and not process_alive(proc.pid)
    with pytest.raises(ValueError, match="--companion-pid is for --lockstep"):
        SitlConfig(companion_pid=os.getpid()).validate()


def test_duration_ends_the_flight_after_the_scenario_start(rig_factory):
    rig = rig_factory(model="paper", scenario="paper", duration=0.5)
    rig.to_offboard_armed()
    for _ in range(100):
        rig.tick(1, thrust=0.5)
        if rig.server._stop_reason:
            break
    assert rig.server._stop_reason == "duration reached"
    assert rig.server.scenario_time == pytest.approx(0.5)


def test_torque_path_applies_actuator_controls_directly(rig_factory):
    rig = rig_factory(model="paper", scenario="paper")
    rig.to_offboard_armed()
    ctrl = [0.1, 0.2, -0.3, 0.6, 0, 0, 0, 0]  # roll, pitch, yaw (FRD), thrust
    rig.client.send(m2.MAVLink_set_actuator_control_target_message(rig.server.t_ms * 1000, 0, 1, 1, ctrl))
    rig.process()
    cmd = rig.server.commander.update(rig.server.t, rig.server.state, 0.01)
    tmax = rig.server.vehicle.torque_max
    assert cmd.mode is ActuatorMode.DIRECT
    assert cmd.thrust == pytest.approx(0.6 * rig.server.vehicle.thrust_max)
    assert cmd.torque == pytest.approx([0.1 * tmax[0], -0.2 * tmax[1], 0.3 * tmax[2]])  # FRD -> FLU


def test_hold_as_mavsdk_offboard_stop_asks_and_statustext_on_the_gcs_link(rig_factory):
    gcs = Client(0, 0)
    rig = rig_factory(model="rigid", scenario="hover", gcs=("127.0.0.1", gcs.port))
    gcs.vehicle = ("127.0.0.1", rig.server.links[1].local[1])
    try:
        hover = rig.server.vehicle.hover_thrust
        rig.to_offboard_armed(thrust=hover * 1.3)
        rig.tick(120, thrust=hover * 1.3)
        rig.client.command(m2.MAV_CMD_DO_SET_MODE, 1, 4, 3)  # HOLD
        rig.process()
        assert rig.client.ack(m2.MAV_CMD_DO_SET_MODE) == m2.MAV_RESULT_ACCEPTED
        z_hold = rig.server.state.position[2]
        rig.tick(500)  # 5 s without setpoints in HOLD: no failsafe, holds altitude
        assert rig.server.commander.failsafe is None
        assert rig.server.state.position[2] == pytest.approx(z_hold, abs=0.3)
        assert abs(rig.server.state.velocity[2]) < 0.05
        gcs.recv(0.2)
        texts = [t for _, t in gcs.texts]
        assert "Mode: OFFBOARD" in texts and "Mode: HOLD" in texts
    finally:
        gcs.close()


def test_param_set_refuses_read_only_and_out_of_range(rig_factory):
    rig = rig_factory(model="paper", scenario="hover")
    c = rig.client
    for name, value in (("UAV_MASS", 5.0), ("COM_OF_LOSS_T", -1.0), ("COM_OF_LOSS_T", float("nan"))):
        c.send(m2.MAVLink_param_set_message(1, 1, name.encode(), value, m2.MAV_PARAM_TYPE_REAL32))
        rig.process()
        echo = c.wait_for("PARAM_VALUE", pred=lambda m, n=name: m.param_id == n)
        assert echo.param_value == pytest.approx(rig.server.params[name]) and echo.param_value != value
    assert rig.server.params["UAV_MASS"] == pytest.approx(2.33)
    c.send(m2.MAVLink_param_request_read_message(1, 1, b"", 0))
    rig.process()
    assert c.wait_for("PARAM_VALUE").param_id == "MPC_THR_HOVER"


def test_real_time_mode_is_paced_by_the_clock(rig_factory):
    """Never faster than --speed (a lower bound would depend on the machine's load, so none is set)."""
    rig = rig_factory(model="rigid", scenario="hover", speed=4.0)
    th = threading.Thread(target=rig.server.run)
    th.start()
    time.sleep(0.5)
    rig.server.stop("test")
    th.join(5)
    s = rig.server.summary()
    assert 0 < s.sim_time <= 4.0 * s.wall_time + 0.02
    assert s.exit_reason == "test"


def bytewise(value: int) -> float:
    """An INT32 parameter's value as PX4 carries it in PARAM_SET's float (its bytes)."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_paper_scenario_failsafe_lands_even_below_home_and_clears_on_disarm(rig_factory):
    """The paper scenario has no ground plane and starts falling below z = 0: a landing failsafe
    (COM_OBL_RC_ACT 4, set as a PX4 client sets an INT32: its bytes) must still end."""
    rig = rig_factory(model="paper", scenario="paper")
    c = rig.client
    for name, value, ptype in (("COM_OBL_RC_ACT", bytewise(4), m2.MAV_PARAM_TYPE_INT32),
                               ("COM_DISARM_LAND", 0.5, m2.MAV_PARAM_TYPE_REAL32)):
        c.send(m2.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
    rig.to_offboard_armed(thrust=0.3)
    assert rig.server.params["COM_OBL_RC_ACT"] == 4
    rig.tick(30, thrust=0.3)  # falling
    assert rig.server.state.position[2] < 0
    rig.tick(1600)  # silent: failsafe, land on a ground below the vehicle, land detector (1 s), then disarm
    cmd = rig.server.commander
    assert cmd.failsafe_count == 1 and not cmd.armed and cmd.failsafe is None
    assert rig.server.state.on_ground and rig.server.plant.touchdown_speed_max < 1.0
    # back in OFFBOARD (the mode the failsafe flew over), where it may not arm without a stream
    assert rig.client.last["HEARTBEAT"].system_status == m2.MAV_STATE_UNINIT
    texts = [t for _, t in rig.client.texts]
    assert texts.index("Failsafe: offboard lost, landing") < texts.index("Mode: LAND")
    assert "Mode: HOLD" not in texts
    # resuming OFFBOARD takes the landing ground away again (the paper scenario has none)
    rig.to_offboard_armed(thrust=0.6)
    assert not rig.server.plant.ground


@pytest.mark.parametrize("action, mode", [(0, FlightMode.POSCTL), (1, FlightMode.ALTCTL), (5, FlightMode.AUTO_LOITER),
                                          (7, FlightMode.OFFBOARD)])
def test_offboard_loss_takes_px4s_action_of_com_obl_rc_act(rig_factory, action, mode):
    """As PX4: COM_OF_LOSS_T after the last setpoint, COM_OBL_RC_ACT's mode (0, PX4's default: position
    mode), MAV_STATE_CRITICAL; 7 disarms. In position and altitude mode without sticks PX4 descends level
    at MPC_LAND_SPEED, the mode unchanged, and disarms COM_DISARM_LAND after the landing; HOLD holds."""
    rig = rig_factory(model="rigid", scenario="hover", params=(("COM_OBL_RC_ACT", float(action)),))
    rig.to_offboard_armed(thrust=0.5)
    hover = rig.server.params["MPC_THR_HOVER"]
    rig.tick(150, thrust=hover * 1.1)  # up off the ground
    rig.tick(100, thrust=hover)
    assert float(rig.server.state.position[2]) > 0.3
    rig.tick(99)
    assert rig.server.commander.mode is FlightMode.OFFBOARD  # 0.99 s without setpoints: still offboard
    rig.tick(200)
    cmd = rig.server.commander
    assert cmd.mode is mode and cmd.failsafe_count == 1 and cmd.armed is (action != 7)
    hb = rig.client.last["HEARTBEAT"]
    assert (hb.custom_mode >> 16) & 0xFF == mode.value[0]
    if action == 7:
        return
    assert hb.system_status == m2.MAV_STATE_CRITICAL
    rig.tick(150)  # the climb it had at the failsafe taken out
    z1 = float(rig.server.state.position[2])
    rig.tick(100)
    dz = float(rig.server.state.position[2]) - z1
    if action == 5:
        assert z1 > 0.3 and abs(dz) < 0.05  # held, in the air
        return
    land = rig.server.params["MPC_LAND_SPEED"]
    assert dz == pytest.approx(-land * 1.0, rel=0.2)  # 1 s at MPC_LAND_SPEED (the real PX4: 0.53-0.77 m/s)
    assert np.max(np.abs(rig.server.state.euler[:2])) < 0.01  # level
    p = rig.server.params
    rig.tick(int(100 * (z1 / land + 1.0 + p["LNDMC_TRIG_TIME"] + p["COM_DISARM_LAND"])))
    assert not cmd.armed and rig.server.state.on_ground
    assert [t for _, t in rig.client.texts][-2:] == ["Landing detected", "Disarmed after landing"]
    # the disarm ends the failsafe, and PX4 shows the mode the user had chosen again, unable to arm there
    rig.tick(1)
    hb = rig.client.last["HEARTBEAT"]
    assert cmd.mode is FlightMode.OFFBOARD and hb.system_status == m2.MAV_STATE_UNINIT


def test_unmodelled_offboard_loss_actions_are_refused_with_a_reason(rig_factory):
    rig = rig_factory(model="paper", scenario="hover")
    for value in (2, 3, 6):
        rig.client.send(m2.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", bytewise(value),
                                                     m2.MAV_PARAM_TYPE_INT32))
        rig.tick(2)
    assert rig.server.params["COM_OBL_RC_ACT"] == 0
    assert [t for _, t in rig.client.texts].count("Param rejected: COM_OBL_RC_ACT=3: only 0,1,4,5,7") == 1
    with pytest.raises(ValueError, match="COM_OBL_RC_ACT=6: only 0,1,4,5,7"):
        SitlServer(SitlConfig(local=("127.0.0.1", 0), params=(("COM_OBL_RC_ACT", 6.0),)))
    with pytest.raises(ValueError, match="no such parameter"):
        SitlServer(SitlConfig(local=("127.0.0.1", 0), params=(("COM_OBL_RC_AKT", 4.0),)))


def test_px4_sends_its_own_rates_until_asked(rig_factory):
    """Unasked, PX4's rates (measured on its SITL): ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50 Hz,
    LOCAL_POSITION_NED 30 Hz; SET_MESSAGE_INTERVAL changes them, 0 restores the default."""
    rig = rig_factory(model="paper", scenario="hover")

    def counts(n: int = 300) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in rig.tick(n):
            out[m.get_type()] = out.get(m.get_type(), 0) + 1
        return out

    first = counts()
    assert (first["ATTITUDE"], first["ATTITUDE_QUATERNION"], first["LOCAL_POSITION_NED"]) == (300, 150, 90)
    rig.client.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10000)
    rig.tick(1)
    assert counts()["LOCAL_POSITION_NED"] == 300
    rig.client.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0)
    rig.tick(1)
    assert counts()["LOCAL_POSITION_NED"] == 90


def test_control_period_must_be_whole_physics_steps():
    with pytest.raises(ValueError, match="whole number"):
        SitlConfig(control_period=0.0125, physics_rate=1000.0).validate()
    with pytest.raises(ValueError, match="physics-rate"):
        SitlConfig(physics_rate=500.0).validate()


def test_vehicle_sends_from_its_bound_port_and_answers_a_udpout_client(rig_factory):
    """Clients reply to the source address, and a udpout-style client (sending first) is answered."""
    import socket as so

    rig = rig_factory(model="paper", scenario="hover")
    vport = rig.server.main.local[1]
    rig.server.step()
    rig.client.sock.settimeout(1.0)
    _, src = rig.client.sock.recvfrom(65535)
    assert src == ("127.0.0.1", vport)
    # a second client the vehicle was not configured for: it speaks first, then gets telemetry too
    out = so.socket(so.AF_INET, so.SOCK_DGRAM)
    try:
        out.bind(("127.0.0.1", 0))
        out.settimeout(1.0)
        mav = m2.MAVLink(None, 200, 191)
        out.sendto(m2.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mav), ("127.0.0.1", vport))
        rig.process()
        rig.server.step()
        data, src = out.recvfrom(65535)
        kinds = {m.get_type() for m in m2.MAVLink(None).parse_buffer(data) or []}
        assert src == ("127.0.0.1", vport) and "ATTITUDE" in kinds
    finally:
        out.close()


def test_wind_profile_acts_through_the_drag(tmp_path):
    """A steady wind w in a profile file pushes the vehicle like the force K_zeta w."""
    from sitl_sim.scenario import make_scenario
    from sitl_sim.vehicle import load_vehicle

    v = load_vehicle()
    f = tmp_path / "wind.csv"
    f.write_text("# steady 5 m/s wind from the west (towards +x, ENU)\nt,wx\n0,5\n100,5\n")
    scn = make_scenario("hover", v, disturbance_file=f)
    d = scn.disturbance.sample(np.array([1.0, 50.0, 200.0]))
    assert d[0, 0] == pytest.approx(v.body.drag_translational[0] * 5.0)
    assert d[1, 0] == pytest.approx(d[0, 0]) and d[2, 0] == 0.0 and np.all(d[:, 1:] == 0.0)
