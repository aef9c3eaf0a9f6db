"""uav-ctl's ArduPilot path, in CI: the companion flies `uav-sitl --firmware ardupilot` (lockstep) as it
flew real ArduCopter SITL 5a54d9a2 (tests/bridge/test_real_autopilots.py, opt-in): it finds only a
heartbeat, asks for its streams with SET_MESSAGE_INTERVAL, waits out the readiness phase, sets
GUID_OPTIONS bit 3, flies GUIDED_NOGPS with attitude + thrust setpoints and leaves it in LAND.

The figures it must reach are the real flight's (docs/real-autopilots.md: the figure eight with
r3f2-irl-ff, RMS after 10 s 0.057-0.070 m on the ArduCopter airframe file), within 20 %; and a
lockstep flight is deterministic, so the same flight over UDP and over TCP (ArduPilot SITL's port
5760 is a TCP server) is equal to the last digit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sitl_sim.link import free_tcp_port
from tests.sitl_pair import fly_against_sitl, udp_link

VEHICLE = Path(__file__).resolve().parents[2] / "sitl_sim" / "vehicles" / "ardupilot_quad.toml"
REAL_RMS = (0.057, 0.070)  # [m] after 10 s on real ArduCopter SITL (docs/real-autopilots.md)


def _flight(tmp_path: Path, name: str, tcp: bool, duration: float = 30.0) -> tuple[dict, dict, str]:
    """One lockstep flight over UDP, or over TCP as real ArduPilot SITL serves its port 5760."""
    sitl_json, ctl_json = tmp_path / f"{name}_sitl.json", tmp_path / f"{name}_ctl.json"
    if tcp:
        port = free_tcp_port()
        link, connect = ["--tcp", f"127.0.0.1:{port}"], f"tcp:127.0.0.1:{port}"
    else:
        link, connect = udp_link()
    ctl = fly_against_sitl(["--firmware", "ardupilot", "--ready-time", "1", "--scenario", "hover",
                            "--vehicle", str(VEHICLE), *link, "--lockstep", "--lockstep-timeout", "2",
                            "--duration", f"{duration + 10:g}", "--summary-json", str(sitl_json), "--quiet"],
                           # the paper's learner, as the real ArduCopter was flown (docs/real-autopilots.md)
                           ["--connect", connect, "--duration", f"{duration:g}", "--controller", "r3f2-irl-ff",
                            "--learner", "paper", "--vehicle", str(VEHICLE), "--no-zenoh", "--json", str(ctl_json)],
                           timeout=240,
                           listen_first=1.0 if tcp else 0.0)  # a refused tcp: connect is an error
    return json.loads(ctl_json.read_text()), json.loads(sitl_json.read_text()), ctl.stderr


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ardupilot")
    return _flight(tmp, "udp", tcp=False), _flight(tmp, "tcp", tcp=True)


def test_uav_ctl_finds_arducopter_asks_for_its_streams_waits_and_flies(flights):
    (s, sitl, err), _ = flights
    assert s["dialect"] == "ardupilot" and s["exit_reason"] == "duration reached" and not s["torque_path"]
    att, pos = s["streams"]["ATTITUDE"], s["streams"]["LOCAL_POSITION_NED"]
    assert att["set_message_interval"] == "accepted" and pos["set_message_interval"] == "accepted", s["streams"]
    assert att["measured_hz"] >= 95 and pos["measured_hz"] >= 95, s["streams"]
    assert "PreArm: " in err or "Arm: " in err or "origin set" in err  # it heard the readiness phase
    assert s["velocity"]["source"] == "consistent with position" and s["sample_times"] == "stamped"
    # the companion's setpoints before GUIDED_NOGPS were ignored (STABILIZE takes none), never refused
    link = sitl["links"]["offboard"]
    assert link["setpoints_ignored"] > 0 and link["rejected_fields"] == 0 and link["unsupported"] == 0
    assert sitl["final_mode"] == "LAND" and sitl["failsafes"] == 0  # left landing (the dialect's hold)


def test_the_figures_are_the_real_arducopters_within_20_percent(flights):
    (s, _, _), _ = flights
    lo, hi = REAL_RMS
    print(f"RMS after 10 s {s['rms_pos_after_10s']:.4f} m (real ArduCopter {lo}-{hi} m); J1 {s['J1']:.4f}")
    assert 0.8 * lo <= s["rms_pos_after_10s"] <= 1.2 * hi, s["rms_pos_after_10s"]
    assert s["position"]["status"] == "learned"  # as on the real one (validated in flight)


def test_the_flight_over_tcp_equals_the_flight_over_udp_to_the_last_digit(flights):
    # lockstep flights are deterministic, and the transport carries the same frames: the same flight
    (a, _, _), (b, sitl_b, _) = flights
    assert (a["J1"], a["J2"], a["ticks"]) == (b["J1"], b["J2"], b["ticks"])
    assert b["link"]["accepted"] > 0 and sitl_b["links"]["offboard"]["bad_crc"] == 0


def test_a_learner_that_cannot_take_stamped_samples_is_refused_before_arming(tmp_path):
    """ArduPilot stamps its samples with its estimator's instants; the instruments (``--learner
    model-free-ekf``: IV for the position game) take regular samples only. uav-ctl says so on the ground,
    after the dialect is known and before it arms, instead of failing once the flight has started."""
    link, connect = udp_link()
    sitl_json = tmp_path / "sitl.json"
    ctl = fly_against_sitl(["--firmware", "ardupilot", "--ready-time", "1", "--scenario", "hover",
                            "--vehicle", str(VEHICLE), *link, "--lockstep", "--lockstep-timeout", "2", "--duration", "20",
                            "--summary-json", str(sitl_json), "--quiet"],
                           ["--connect", connect, "--duration", "5", "--vehicle", str(VEHICLE), "--no-zenoh",
                            "--learner", "model-free-ekf"], timeout=120, exit_code=1)
    last = ctl.stderr.strip().splitlines()[-1]
    assert last.startswith("uav-ctl: error: ardupilot stamps its samples") and "--learner model-free" in last, ctl.stderr
    summary = json.loads(sitl_json.read_text())
    assert summary["armed"] is False and summary["scenario_time"] == 0.0 and summary["final_mode"] == "STABILIZE"


def test_uav_ctl_arranged_the_gcs_failsafe_and_restored_it_at_the_end(flights):
    (s, _, err), _ = flights
    changed = {c["name"]: (c["old"], c["new"], c["restored"]) for c in s["failsafe_params"]}
    # ArduCopter's defaults, then this companion's heartbeat, LAND, 2 s; all put back at the clean exit
    assert changed == {"SYSID_MYGCS": (255, 245, True), "FS_GCS_ENABLE": (0, 5, True), "FS_GCS_TIMEOUT": (5, 2, True)}
    assert "uav-ctl: restored SYSID_MYGCS 255, FS_GCS_ENABLE 0, FS_GCS_TIMEOUT 5" in err.splitlines()
