"""uav-conformance: the scripted client sequence run against our SITL records what a PX4-like
vehicle answers (the oracle is PX4's documented and measured behaviour: OFFBOARD refused without a
setpoint stream, accepted with one, a failsafe to position mode after COM_OF_LOSS_T without setpoints,
an unknown command UNSUPPORTED), the diff tells same from different, measurements within a tolerance,
and each personality answers what `uav-ctl` relies on as the real autopilot did (its record, checked
in as data, is the oracle), with nothing else different than what docs/conformance.md lists."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from sitl_sim.firmware.px4 import (
    EVENT_ARM_DENIED, EVENT_ARMED_BY, EVENT_DISARMED_BY, EVENT_FAILSAFE, EVENT_LANDING_DETECTED, EVENT_LANDING_HERE,
    EVENT_TAKEOFF)
from sitl_sim.link import free_udp_port
from tools.conformance import diff
from tools.processes import stop

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]
REAL_PX4 = ROOT / "docs" / "conformance" / "px4-752ecd3d.json"
# what uav-ctl's PX4 dialects rely on (bridge/dialects.py, bridge/companion.py)
RELIED_ON_PX4 = (
    "heartbeat.autopilot", "heartbeat.type", "heartbeat.main_mode", "heartbeat.sub_mode", "heartbeat.armed",
    "arm_before_ready.ack", "arm_before_ready.prearm_ok", "params.MPC_THR_HOVER.type",
    "set_message_interval.acks.ATTITUDE", "set_message_interval.acks.LOCAL_POSITION_NED",
    "set_message_interval.rates.ATTITUDE", "set_message_interval.rates.LOCAL_POSITION_NED",
    "readiness.prearm_bit_seen", "offboard_no_stream.ack", "offboard.ack", "offboard.main_mode", "arm.ack",
    "arm.main_mode", "arm.armed", "setpoint_loss.changes.0.main_mode", "unsupported_command.ack", "land.ack",
)
# where ours differs, and why (docs/conformance.md): anything else that differs is drift
KNOWN_DIFFERENT_PX4 = {
    # streams of sensors and targets this SITL does not model (no GPS, rangefinder, barometer, no targets)
    "unasked_streams.ATTITUDE_TARGET", "unasked_streams.DISTANCE_SENSOR", "unasked_streams.GLOBAL_POSITION_INT",
    "unasked_streams.POSITION_TARGET_LOCAL_NED", "unasked_streams.SCALED_PRESSURE", "unasked_streams.SYSTEM_TIME",
    "setpoint_loss.altitude_m",  # landed: the real one's estimate reads -0.6 to 1 m on the ground; ours, the truth
}


def test_the_px4_personality_answers_what_uav_ctl_relies_on_as_real_px4_did(tmp_path):
    vport, cport = free_udp_port(), free_udp_port()
    # as stock PX4 SIH: its airframe file, PX4's default MPC_THR_HOVER (0.5), no UAV_* parameters
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             "--stock-params", "--model", "rigid", "--vehicle",
                             str(ROOT / "sitl_sim/vehicles/px4_sih_quadx.toml"),
                             "--scenario", "hover", "--ready-time", "2", "--quiet"])
    out = tmp_path / "ours.json"
    try:
        res = subprocess.run([str(BIN / "uav-conformance"), "record", "--target", f"udpin:127.0.0.1:{cport}",
                              "--ready-timeout", "2", "--loss-watch", "15", "--land-timeout", "2", "--json", str(out),
                              "--quiet"], capture_output=True, text=True, timeout=150)
    finally:
        stop(sitl)
    assert res.returncode == 0, res.stderr
    rec = json.loads(out.read_text())
    st = rec["steps"]
    assert rec["firmware"] == "px4" and "incomplete" not in rec
    assert st["heartbeat"]["autopilot"] == "MAV_AUTOPILOT_PX4" and st["heartbeat"]["armed"] is False
    # before its checks pass (--ready-time 2), as the real PX4 SITL right after boot: UNINIT, arming refused
    assert st["heartbeat"]["system_status"] == 0
    assert st["arm_before_ready"]["ack"] == "TEMPORARILY_REJECTED" and st["arm_before_ready"]["prearm_ok"] is False
    assert st["offboard_no_stream"]["system_status"] == 0 and st["offboard"]["system_status"] == 3
    # disarmed, OFFBOARD without a stream is taken, as the real PX4 SITL took it
    assert st["offboard_no_stream"]["ack"] == "ACCEPTED" and st["offboard_no_stream"]["main_mode"] == 6
    assert st["offboard"]["ack"] == "ACCEPTED" and st["arm"]["ack"] == "ACCEPTED"
    assert st["arm"]["main_mode"] == 6 and st["arm"]["armed"] is True
    assert st["climb_hold"]["climb_m"] > 0.5  # 1.15 x hover thrust climbs
    # out of OFFBOARD after COM_OF_LOSS_T (1 s) into position mode (COM_OBL_RC_ACT 0), CRITICAL; without sticks
    # it descends at MPC_LAND_SPEED, lands, disarms, and shows OFFBOARD again, unable to arm (UNINIT)
    changes = st["setpoint_loss"]["changes"]
    assert [(c["main_mode"], c["armed"], c["system_status"]) for c in changes] == [(3, True, 5), (6, False, 0)]
    assert 0.9 < changes[0]["after_s"] < 2.0
    (t3, z3), (t5, z5) = (next(p for p in rec["altitude_after_loss_m"] if p[0] >= t) for t in (3.0, 5.0))
    assert 0.8 * 0.7 < (z3 - z5) / (t5 - t3) < 1.2 * 0.7  # down at MPC_LAND_SPEED (0.7 m/s)
    assert st["unsupported_command"]["ack"] == "UNSUPPORTED" and st["land"]["ack"] == "ACCEPTED"
    assert st["params"]["MPC_THR_HOVER"] == {"value": 0.5, "type": "REAL32"}
    # the pre-arm bit as PX4 sets it (in health only, once its checks pass)
    assert st["readiness"]["prearm_bit_seen"] is True and st["readiness"]["prearm_ok_after_s"] is not None
    # against the real PX4's record
    real = json.loads(REAL_PX4.read_text())
    # the EVENTs this personality sends, in the same steps, with the same levels and arguments (the real
    # one's arming-check and health reports, which ours does not model, left out)
    modelled = {e[0] for e in (EVENT_ARM_DENIED, EVENT_ARMED_BY, EVENT_TAKEOFF, EVENT_FAILSAFE, EVENT_LANDING_DETECTED,
                               EVENT_DISARMED_BY, EVENT_LANDING_HERE)}
    told = lambda r: [(e["step"], e["id"], e["log_levels"], e["arguments"]) for e in r["events"] if e["id"] in modelled]  # noqa: E731
    assert told(rec) == told(real) and len(told(real)) == 7
    rows = {k: (a, b, ok) for k, a, b, ok in diff(real, rec)}
    assert not [k for k in RELIED_ON_PX4 if not rows[k][2]], {k: rows[k] for k in RELIED_ON_PX4}
    drift = {k: v for k, v in rows.items() if not v[2] and k not in KNOWN_DIFFERENT_PX4}
    assert not drift, drift


def test_the_diff_tells_same_from_different():
    real = {"steps": {"arm": {"ack": "ACCEPTED", "main_mode": 6}, "rates": {"ATTITUDE": 100.0},
                      "loss": {"after_s": 1.1}, "only_real": 1}}
    ours = {"steps": {"arm": {"ack": "ACCEPTED", "main_mode": 4}, "rates": {"ATTITUDE": 90.0},
                      "loss": {"after_s": 3.0}, "only_ours": 2}}
    rows = {k: (a, b, ok) for k, a, b, ok in diff(real, ours)}
    assert rows["arm.ack"][2] and not rows["arm.main_mode"][2]
    assert rows["rates.ATTITUDE"][2]  # a rate within 20 %
    assert not rows["loss.after_s"][2]  # a time 1.9 s off
    assert rows["only_real"] == (1, "—", False) and rows["only_ours"] == ("—", 2, False)
    # a status is a value, not a measurement (ACTIVE 4 is not CRITICAL 5); mode changes are read from 1-Hz
    # HEARTBEATs, so their times are the same within one heartbeat period more, and each field is a row
    real = {"steps": {"arm": {"system_status": 4}, "setpoint_loss": {"changes": [{"after_s": 1.84, "main_mode": 3}]}}}
    ours = {"steps": {"arm": {"system_status": 5}, "setpoint_loss": {"changes": [{"after_s": 1.02, "main_mode": 3},
                                                                                 {"after_s": 3.0, "main_mode": 4}]}}}
    rows = {k: (a, b, ok) for k, a, b, ok in diff(real, ours)}
    assert not rows["arm.system_status"][2]
    assert rows["setpoint_loss.changes.0.after_s"][2] and rows["setpoint_loss.changes.0.main_mode"][2]
    assert rows["setpoint_loss.changes.1.main_mode"] == ("—", 4, False)
    assert not diff({"steps": {"loss": {"after_s": 1.84}}}, {"steps": {"loss": {"after_s": 1.02}}})[0][3]


REAL_ARDUPILOT = ROOT / "docs" / "conformance" / "ardupilot-5a54d9a2.json"
# what uav-ctl's ArduPilot dialect relies on (bridge/dialects.py, bridge/companion.py): these must answer as the
# real ArduCopter did
RELIED_ON_ARDUPILOT = (
    "heartbeat.autopilot", "heartbeat.type", "heartbeat.custom_mode", "heartbeat.armed",
    "arm_before_ready.ack", "params.MOT_THST_HOVER.type", "params.GUID_OPTIONS.value", "params.GUID_OPTIONS.type",
    "params.GUID_TIMEOUT.value", "set_message_interval.acks.ATTITUDE", "set_message_interval.acks.LOCAL_POSITION_NED",
    "set_message_interval.rates.ATTITUDE", "offboard_no_stream.ack", "offboard_no_stream.custom_mode", "offboard.ack",
    "offboard.custom_mode", "arm.ack", "arm.custom_mode", "arm.armed", "setpoint_loss.changes",
    "unsupported_command.ack", "land.ack",
)
# where ours differs, and why (docs/conformance.md): anything else that differs is drift
KNOWN_DIFFERENT_ARDUPILOT = {
    "params.MOT_THST_HOVER.value",  # ours: the airframe file's true hover throttle; ArduPilot: copter.parm's 0.39, learned
    "set_message_interval.rates.LOCAL_POSITION_NED",  # ready in 1 s here (--ready-time), 40 s on the real one
    "readiness.local_position_after_s", "readiness.prearm_ok_after_s",  # the same
    "climb_hold.climb_m", "climb_hold.hold_m", "setpoint_loss.altitude_m",  # its take-off lag is not modelled
    "land.disarmed_after_s",  # from the altitude the climb reached
}


def test_the_ardupilot_personality_answers_what_uav_ctl_relies_on_as_real_arducopter_did(tmp_path):
    vport, cport = free_udp_port(), free_udp_port()
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--firmware", "ardupilot", "--ready-time", "1",
                             "--vehicle", str(REAL_ARDUPILOT.parents[2] / "sitl_sim/vehicles/ardupilot_quad.toml"),
                             "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}", "--scenario", "hover",
                             "--quiet"])
    out = tmp_path / "ours.json"
    try:
        # the loss watch outlasts GUID_TIMEOUT (3 s): no mode change even then
        res = subprocess.run([str(BIN / "uav-conformance"), "record", "--target", f"udpin:127.0.0.1:{cport}",
                              "--ready-timeout", "10", "--loss-watch", "4", "--land-timeout", "15", "--json", str(out),
                              "--quiet"], capture_output=True, text=True, timeout=150)
    finally:
        stop(sitl)
    assert res.returncode == 0, res.stderr
    ours = json.loads(out.read_text())
    assert ours["firmware"] == "ardupilot" and "incomplete" not in ours
    rows = {k: (a, b, ok) for k, a, b, ok in diff(json.loads(REAL_ARDUPILOT.read_text()), ours)}
    assert not [k for k in RELIED_ON_ARDUPILOT if not rows[k][2]], {k: rows[k] for k in RELIED_ON_ARDUPILOT}
    drift = {k: v for k, v in rows.items() if not v[2] and k not in KNOWN_DIFFERENT_ARDUPILOT}
    assert not drift, drift
    assert ours["steps"]["land"]["disarmed_after_s"] is not None  # it did land and disarm


def test_the_counts_on_the_pages_are_the_checked_in_records():
    # README and docs/conformance.md say "N of M the same": each figure must be the diff of the records
    # in docs/conformance/, and no other "N of M" may stand beside it
    import re

    root = REAL_ARDUPILOT.parents[2]
    rec = lambda name: json.loads((root / "docs" / "conformance" / name).read_text())  # noqa: E731
    for real, ours in (("ardupilot-5a54d9a2.json", "uav-sitl-ardupilot.json"), ("px4-752ecd3d.json", "uav-sitl-px4.json")):
        rows = diff(rec(real), rec(ours))
        same, total = sum(ok for *_, ok in rows), len(rows)
        for page in (root / "README.md", root / "docs" / "conformance.md"):
            found = set(re.findall(rf"(\d+) of {total}\b", page.read_text()))
            assert found == {str(same)}, (page.name, real, found, same)
