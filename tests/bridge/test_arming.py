"""Arming a vehicle that is not ready: the companion quotes what the vehicle says stands in the way
(ArduPilot's "PreArm: ..." STATUSTEXT, SYS_STATUS's pre-arm bit and unhealthy sensors as PX4 reports
them), retries at a bounded rate, and gives up after --ready-timeout with that reason. The vehicle's
words are the test's own (the oracle); the companion is driven frame by frame on a fake link."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as m2

from bridge.companion import CompanionError, Phase
from tests.bridge.test_fuzz_companion import PARAMS, Rig, vehicle_heartbeat, wire

PREARM = m2.MAV_SYS_STATUS_PREARM_CHECK
GPS = m2.MAV_SYS_STATUS_SENSOR_GPS


def _not_ready(rig: Rig) -> None:
    rig.comp._handle(wire(m2.MAVLink_statustext_message(m2.MAV_SEVERITY_CRITICAL, b"PreArm: Need 3D Fix")))
    present = PREARM | GPS
    rig.comp._handle(wire(m2.MAVLink_sys_status_message(present, present, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)))


def _arm_commands(rig: Rig) -> int:
    return sum(1 for m in rig.link.sent if m.get_msgId() == m2.MAVLINK_MSG_ID_COMMAND_LONG
               and m.command == m2.MAV_CMD_COMPONENT_ARM_DISARM)


def test_a_refused_arm_is_explained_retried_at_a_bounded_rate_and_then_flown():
    rig = Rig()
    said: list[str] = []
    rig.comp.cfg.progress = said.append
    rig.comp.cfg.arm_retry = 0.2
    rig.connect()
    rig.drive_to(Phase.ARM)
    while rig.pending() != m2.MAV_CMD_COMPONENT_ARM_DISARM:
        rig.clean_tick()
    _not_ready(rig)
    rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_DENIED)
    refusal = [s for s in said if s.startswith("arming refused")]
    assert refusal and "MAV_RESULT_DENIED" in refusal[0] and "'PreArm: Need 3D Fix'" in refusal[0]
    assert "SYS_STATUS: pre-arm checks failing (unhealthy: gps)" in refusal[0], refusal
    sent = _arm_commands(rig)
    for _ in range(10):  # 100 ms of telemetry in well under the 0.2-s retry: no new arm command
        rig.clean_tick()
    assert _arm_commands(rig) == sent
    time.sleep(0.25)
    rig.clean_tick()
    assert _arm_commands(rig) == sent + 1 and rig.pending() == m2.MAV_CMD_COMPONENT_ARM_DISARM
    rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert rig.comp.phase is Phase.FLY and rig.comp.summary()["arm_refusals"] == 1


def _waiting_for_the_arm_ack(ack_grace: float) -> Rig:
    rig = Rig()
    rig.comp.cfg.progress = lambda s: None
    rig.comp.cfg.ack_grace = ack_grace
    rig.connect()
    rig.drive_to(Phase.ARM)
    while rig.pending() != m2.MAV_CMD_COMPONENT_ARM_DISARM:
        rig.clean_tick()
    return rig


def test_a_refusal_contradicted_by_an_acceptance_within_the_grace_was_not_ours():
    # without signing, a sender with our ids (test_flood spoofs them with NaN commands) gets refusals
    # addressed to us; the vehicle's acceptance of our own arm comes right after
    rig = _waiting_for_the_arm_ack(ack_grace=0.2)
    stamp = rig.comp._arm_stamp
    rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_DENIED)
    rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_IN_PROGRESS)  # not an answer either way
    assert rig.comp.phase is Phase.ARM and rig.pending() == m2.MAV_CMD_COMPONENT_ARM_DISARM
    rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM)
    s = rig.comp.summary()
    assert rig.comp.phase is Phase.FLY and rig.comp._t0_ms == stamp
    assert s["arm_refusals"] == 0 and s["refusals_contradicted"] == 1
    # the flight's first setpoint is the controller's, stamped with the arm tick (no neutral one before it)
    att = [m for m in rig.link.sent if m.get_msgId() == m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET]
    assert [m.time_boot_ms for m in att].count(stamp) == 1


def test_a_refusal_nothing_contradicts_stands_after_the_grace():
    rig = _waiting_for_the_arm_ack(ack_grace=0.15)
    t = time.monotonic()
    rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_DENIED)
    while rig.comp.arm_refusals == 0 and time.monotonic() - t < 2.0:
        rig.comp._settle_refusal(time.monotonic())
        time.sleep(0.005)
    took = time.monotonic() - t
    assert rig.comp.arm_refusals == 1 and 0.15 <= took < 0.5, took
    assert rig.pending() is None and rig.comp.phase is Phase.ARM


def test_a_vehicle_that_never_arms_ends_the_attempt_with_its_reason():
    rig = Rig()
    rig.comp.cfg.progress = lambda s: None
    rig.comp.cfg.arm_retry, rig.comp.cfg.ready_timeout = 0.01, 0.3
    rig.connect()
    rig.drive_to(Phase.ARM)
    _not_ready(rig)
    end = time.monotonic() + 5.0
    with pytest.raises(CompanionError, match=r"refused to arm for \d+ s .*'PreArm: Need 3D Fix'.*--ready-timeout"):
        while time.monotonic() < end:
            if rig.pending() == m2.MAV_CMD_COMPONENT_ARM_DISARM:
                rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_TEMPORARILY_REJECTED)
            rig.clean_tick()
            time.sleep(0.01)
    assert rig.comp.arm_refusals >= 3


def test_px4_says_not_ready_by_leaving_the_prearm_bit_out_of_health():
    # measured on PX4 SITL: the pre-arm bit is never present or enabled, and healthy only once ready
    rig = Rig(answers={"MPC_THR_HOVER": PARAMS["MPC_THR_HOVER"]})  # no UAV_* parameters: real PX4, not our SITL
    said: list[str] = []
    rig.comp.cfg.progress = said.append
    rig.connect()
    assert rig.comp.dialect.name == "px4"
    rig.drive_to(Phase.ARM)
    rig.comp._handle(wire(m2.MAVLink_sys_status_message(GPS, GPS, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert rig.comp.prearm_state() == "SYS_STATUS: pre-arm checks failing (unhealthy: gps)"
    rig.comp._handle(wire(m2.MAVLink_sys_status_message(GPS, GPS, GPS | PREARM, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert rig.comp.prearm_state() == ""


@pytest.mark.parametrize("disarmed_heartbeat", [False, True], ids=["ack-lost", "command-lost"])
def test_an_unanswered_arm_starts_the_clock_where_the_vehicle_armed(disarmed_heartbeat):
    # the arm command goes out at tick S1 and nothing answers within 1 s; the retry at S2 is accepted.
    # ACK lost: the vehicle armed at S1 (its scenario clock started then), so the companion's clock starts
    # at S1, not 1 s or more late at S2 (test_link_faults saw that: 0.16-1.4 m instead of 0.085 m). Command
    # lost: a heartbeat after the wait says disarmed, so the vehicle armed on the retry: S2
    rig = _waiting_for_the_arm_ack(ack_grace=0.0)
    rig.comp.cfg.arm_retry = 0.0
    s1 = rig.comp._arm_stamp
    rig.comp._pending = (rig.pending(), time.monotonic() - 0.01)  # its 1-s wait has run out
    rig.comp._expire_pending(time.monotonic())
    assert rig.comp.phase is Phase.ARM and rig.comp.arm_refusals == 1 and rig.pending() is None
    if disarmed_heartbeat:
        time.sleep(0.01)
        rig.comp._handle(vehicle_heartbeat(armed=False, main_mode=6, sub=0))
    while rig.pending() != m2.MAV_CMD_COMPONENT_ARM_DISARM:
        rig.clean_tick()
    s2 = rig.comp._arm_stamp
    assert s2 > s1
    rig.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert rig.comp.phase is Phase.FLY and rig.comp._t0_ms == (s2 if disarmed_heartbeat else s1)
