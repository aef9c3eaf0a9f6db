"""uav-ctl against the real autopilots' SITLs, unchanged: opt-in, since neither CI nor a fresh clone
has them. Build them outside this repository and point at them:

    UAV_ARDUPILOT_SITL=/path/to/ardupilot/build/sitl/bin/arducopter
    UAV_ARDUPILOT_DEFAULTS=/path/to/ardupilot/Tools/autotest/default_params/copter.parm
    UAV_PX4_SITL=/path/to/PX4-Autopilot/build/px4_sitl_default/bin/px4   (run with the SIH quadrotor;
    UAV_PX4_ETC=/path/to/PX4-Autopilot/build/px4_sitl_default/etc         its ROMFS)

Each SITL runs with its stock defaults inside a private network namespace (``unshare -n``, loopback
up: ArduPilot's SITL binds 0.0.0.0 and nothing may leave 127.0.0.1), uav-ctl beside it in the same
namespace, and both are stopped by their process ids.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
VEHICLES = Path(__file__).resolve().parents[2] / "sitl_sim" / "vehicles"  # the SITL airframes' vehicle files
ARDUPILOT = os.environ.get("UAV_ARDUPILOT_SITL")
ARDUPILOT_DEFAULTS = os.environ.get("UAV_ARDUPILOT_DEFAULTS")
PX4 = os.environ.get("UAV_PX4_SITL")
PX4_ETC = os.environ.get("UAV_PX4_ETC")


def _netns_available() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


def _in_netns(script: str, timeout: float) -> subprocess.CompletedProcess:
    """Run a bash script in a new network namespace with only loopback up."""
    return subprocess.run(["unshare", "-n", "bash", "-c", "ip link set lo up\n" + script], capture_output=True,
                          text=True, timeout=timeout)


requires_ardupilot = pytest.mark.skipif(
    not (ARDUPILOT and ARDUPILOT_DEFAULTS and Path(ARDUPILOT).is_file() and Path(ARDUPILOT_DEFAULTS).is_file()
         and _netns_available()),
    reason="the real ArduCopter SITL is not configured: set UAV_ARDUPILOT_SITL (the arducopter binary) and "
           "UAV_ARDUPILOT_DEFAULTS (Tools/autotest/default_params/copter.parm), and run where unshare -n works")


requires_px4 = pytest.mark.skipif(
    not (PX4 and PX4_ETC and Path(PX4).is_file() and Path(PX4_ETC).is_dir() and _netns_available()),
    reason="the real PX4 SITL is not configured: set UAV_PX4_SITL (build/px4_sitl_default/bin/px4) and UAV_PX4_ETC "
           "(build/px4_sitl_default/etc), and run where unshare -n works")


def _fly(tmp_path: Path, sitl_cmd: str, connect: str, duration: float = 30.0, extra: str = "",
         controller: str = "r3f2-irl-ff") -> dict:
    """The SITL started in its own working directory, uav-ctl beside it; both stopped by their ids. The
    summary, with the relearned log's verdicts under ``relearn``."""
    out, err, pid = tmp_path / "ctl.json", tmp_path / "ctl.err", tmp_path / "sitl.pid"
    # exec: the id recorded is the SITL's own, not a subshell's (killing that would leave the SITL running)
    sitl = f"(cd {shlex.quote(str(tmp_path))} && exec env {sitl_cmd} > sitl.out 2>&1) & echo $! > {pid}"
    ctl = (f"{BIN / 'uav-ctl'} --connect {connect} --duration {duration:g} --controller {controller} --no-zenoh "
           f"{extra} --log {tmp_path / 'flight.mcap'} --json {out} 2> {err}")
    stop = (f"p=$(cat {pid}); kill $p; for i in $(seq 50); do kill -0 $p 2>/dev/null || break; sleep 0.2; done; "
            f"kill -9 $p 2>/dev/null; wait $p 2>/dev/null; sleep 0.5; kill -0 $p 2>/dev/null && echo sitl_left=$p; true")
    script = f"{sitl}\nsleep 1\n{ctl}\necho ctl=$?\n{stop}"
    res = _in_netns(script, timeout=400)
    text = err.read_text() if err.exists() else ""
    assert "sitl_left" not in res.stdout, res.stdout  # stopped by its id
    assert "ctl=0" in res.stdout, text[-3000:]
    s = json.loads(out.read_text())
    print(json.dumps({k: s[k] for k in ("ticks", "scenario_s", "rms_pos_after_10s", "J1", "J2", "streams")}, indent=1))
    # the real flight's log replays like ours: its learner, re-run on what it ingested, is the flight's to the bit
    rj = tmp_path / "relearn.json"
    subprocess.run([str(BIN / "uav-replay"), "relearn", str(tmp_path / "flight.mcap"), "--json", str(rj)], check=True,
                   capture_output=True, timeout=300)
    re = json.loads(rj.read_text())
    assert re["position"]["identical_to_flight"] and re["attitude"]["identical_to_flight"], re
    subprocess.run([str(BIN / "uav-plot"), str(tmp_path / "flight.mcap"), "--out", str(tmp_path / "plots")], check=True,
                   capture_output=True, timeout=300)
    for name in ("xy.png", "errors.png"):  # and it plots like ours
        assert (tmp_path / "plots" / name).read_bytes()[:4] == b"\x89PNG"
    assert s["sample_times"] == "stamped"  # the autopilot's stamps are its samples' instants
    s["relearn"] = re
    return s


PX4_CMD = "PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim {px4} -d -w {wd} {etc}"
ARDUPILOT_CMD = "{ap} --model quad --speedup 1 --defaults {defaults} -w"


@requires_px4
def test_uav_ctl_asks_px4_for_its_streams_and_flies(tmp_path):
    env = "PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim"
    s = _fly(tmp_path, f"{env} {shlex.quote(PX4)} -d -w {shlex.quote(str(tmp_path / 'px4'))} {shlex.quote(PX4_ETC)}",
             "udpin:0.0.0.0:14540", extra=f"--vehicle {VEHICLES / 'px4_sih_quadx.toml'} --learner paper")
    att, pos = s["streams"]["ATTITUDE"], s["streams"]["LOCAL_POSITION_NED"]
    assert att["set_message_interval"] == "accepted" and pos["set_message_interval"] == "accepted", s["streams"]
    assert pos["measured_hz"] >= 80, s["streams"]  # PX4's default is 30 Hz: it was asked for more
    assert s["dialect"] == "px4" and s["exit_reason"] == "duration reached"
    assert s["ticks"] / s["scenario_s"] >= 80, (s["ticks"], s["scenario_s"])
    # EKF2's velocity and position disagree (corrected by 0.2-0.35 m/s RMS per axis): flown on a velocity made
    # consistent with the position, the figure eight with feedforward + compensation holds 0.087-0.097 m (0.96
    # m on the velocity as sent)
    assert s["velocity"]["source"] == "consistent with position" and max(s["velocity"]["correction_rms_m_s"]) > 0.1
    assert s["rms_pos_after_10s"] <= 0.10


@requires_ardupilot
def test_uav_ctl_asks_arducopter_for_its_streams_waits_for_it_and_flies(tmp_path):
    # stock SITL defaults (copter.parm, as sim_vehicle.py loads them), -w: no parameters left from a previous run
    s = _fly(tmp_path, f"{shlex.quote(ARDUPILOT)} --model quad --speedup 1 --defaults {shlex.quote(ARDUPILOT_DEFAULTS)} -w",
             "tcp:127.0.0.1:5760", extra=f"--vehicle {VEHICLES / 'ardupilot_quad.toml'} --learner paper")
    att, pos = s["streams"]["ATTITUDE"], s["streams"]["LOCAL_POSITION_NED"]
    # it sends only HEARTBEAT until asked: asked with SET_MESSAGE_INTERVAL, acknowledged, delivered at >= 80 Hz
    assert att["set_message_interval"] == "accepted" and pos["set_message_interval"] == "accepted", s["streams"]
    assert att["measured_hz"] >= 80 and pos["measured_hz"] >= 80, s["streams"]
    assert s["dialect"] == "ardupilot" and s["exit_reason"] == "duration reached"
    assert s["ticks"] / s["scenario_s"] >= 80, (s["ticks"], s["scenario_s"])  # control at the rate delivered
    assert s["velocity"]["source"] == "consistent with position"
    assert s["rms_pos_after_10s"] <= 0.10  # the figure eight with feedforward + compensation (measured 0.057 m)


def _learned_in_flight(s: dict) -> None:
    """The default learner's position game validated and switched within 120 s of the 150-s figure eight,
    its P within 5 % of the GARE of the linear model identified from the flight (whose residual is printed)."""
    p, re = s["position"], s["relearn"]["position"]
    print(f"position: {p['status_text']}; switched at {s['switched_at_s'][0]}; vs identified {re.get('error_vs_identified')}; "
          f"the identified model's residual per axis {re.get('identified', {}).get('fits')}")
    assert p["v_estimate"] == "model-free" and p["status"] == "learned", p["status_text"]
    assert s["switched_at_s"][0] is not None and s["switched_at_s"][0] <= 120.0, s["switched_at_s"]
    assert re["error_vs_identified"]["P"] <= 0.05, re["error_vs_identified"]


@requires_ardupilot
def test_the_default_learner_learns_arducopters_position_game_within_120_s(tmp_path):
    s = _fly(tmp_path, ARDUPILOT_CMD.format(ap=shlex.quote(ARDUPILOT), defaults=shlex.quote(ARDUPILOT_DEFAULTS)),
             "tcp:127.0.0.1:5760", duration=150.0, controller="r3f2-irl",
             extra=f"--vehicle {VEHICLES / 'ardupilot_quad.toml'}")
    _learned_in_flight(s)


@pytest.fixture(scope="module")
def px4_learning_flight(tmp_path_factory) -> tuple[dict, dict]:
    """One 150-s flight of the default learner on real PX4 SIH with SIH's ground truth in the log (for the
    judgement alone): its summary and ``uav-replay truth``'s report. The model identified from the learner's
    own data leaves 90 % of PX4's unexplained, the one identified from the truth 2.0-8.7 %."""
    tmp_path = tmp_path_factory.mktemp("px4_learning")  # (the tests that use it are marked requires_px4)
    s = _fly(tmp_path, PX4_CMD.format(px4=shlex.quote(PX4), wd=shlex.quote(str(tmp_path / "px4")), etc=shlex.quote(PX4_ETC)),
             "udpin:0.0.0.0:14540", duration=150.0, controller="r3f2-irl",
             extra=f"--vehicle {VEHICLES / 'px4_sih_quadx.toml'} --log-stream HIL_STATE_QUATERNION:50")
    rep = tmp_path / "truth.json"
    res = subprocess.run([str(BIN / "uav-replay"), "truth", str(tmp_path / "flight.mcap"), "--json", str(rep)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    print(res.stdout)
    truth = json.loads(rep.read_text())
    assert max(truth["identified"]["fits"]) < 0.2, truth["identified"]  # the truth's model explains the flight
    return s, truth


@requires_px4
@pytest.mark.xfail(strict=True, reason="open (issue 31): PX4 SIH's estimator is off the truth by 0.07-0.09 m/s where the "
                                       "figure eight moves the vehicle (0.18-0.21 m/s) and its tilt by 0.011 rad (35-40 % "
                                       "of the tilt there); the learner does not converge, relearned on the truth it does "
                                       "(uav-replay truth, docs/real-autopilots.md)")
def test_the_default_learner_learns_px4s_position_game_within_120_s(px4_learning_flight):
    s, truth = px4_learning_flight
    p = s["position"]
    assert p["status"] == "learned" and s["switched_at_s"][0] is not None and s["switched_at_s"][0] <= 120.0, p["status_text"]
    assert truth["learner"]["P_vs_truth_identified"] <= 0.05, truth["learner"]


@requires_px4
def test_px4s_flight_relearned_on_the_truth_learns_within_120_s(px4_learning_flight):
    """What stops the learner on PX4 SIH is the estimator: the same flight's position learner, fed SIH's truth
    (position, velocity, thrust axis) in place of EKF2's, validates within 120 s and within 5 % of the truth's
    GARE (three flights on 2026-12-25: at 43 s, 1.0-2.8 %)."""
    _, truth = px4_learning_flight
    r = truth["relearned_on_truth"]["position, velocity and thrust axis"]
    assert r["status"] == "learned" and r["ended_at_s"] <= 120.0, r
    assert r["P_vs_truth_identified"] <= 0.05, r


def _kill_in_flight(kind: str, tmp_path: Path) -> dict:
    root = Path(__file__).resolve().parents[2]
    res = subprocess.run(["unshare", "-n", "bash", "-c", f"ip link set lo up; cd {shlex.quote(str(root))} && "
                          f"{shlex.quote(sys.executable)} -m tests.bridge.real_sitl_kill {kind} {shlex.quote(str(tmp_path))}"],
                         capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    print(json.dumps(out, indent=1))
    assert "error" not in out, out
    return out


OWN_MODES = {"ardupilot": ("LAND", "RTL", "LOITER", "BRAKE", "SMART_RTL"), "px4": ("POSCTL", "LAND", "LOITER", "RTL",
                                                                               "AUTO", "ALTCTL")}


def _took_over(kind: str, out: dict) -> float | None:
    """[s] after the kill when the autopilot was first in a mode of its own, or disarmed."""
    disarmed = next((t for t, armed in out["armed_after_kill"] if not armed), None)
    own = next((t for t, name in out["modes_after_kill"] if any(name.startswith(m) for m in OWN_MODES[kind])), None)
    times = [t for t in (own, disarmed) if t is not None]
    return min(times) if times else None


def _drift_after(out: dict, took: float) -> float:
    """[m] the largest horizontal distance from where the vehicle was when its autopilot took over."""
    after = [(n, e) for t, n, e in out["track"] if t >= took]
    return max(math.hypot(n - after[0][0], e - after[0][1]) for n, e in after) if after else float("nan")


def _check_takeover(kind: str, out: dict) -> None:
    """Within 5 s a mode of the autopilot's own (or disarmed); then at most 2 m of drift; nothing flies away.
    The figure eight flies at up to ~1 m/s, so the vehicle coasts until the autopilot takes over: the
    distance from the kill point is reported beside."""
    took = _took_over(kind, out)
    assert took is not None and took <= 5.0, out["modes_after_kill"]
    drift = _drift_after(out, took)
    print(f"{kind}: own mode {took:.2f} s after the kill; drift after it {drift:.2f} m; from the kill point at most "
          f"{out['max_distance_from_kill_point']:.2f} m; climb at most {out['max_climb_rate']:.2f} m/s")
    assert drift <= 2.0 and out["max_distance_from_kill_point"] < 10.0 and out["max_climb_rate"] < 3.0, out


@requires_ardupilot
def test_killing_uav_ctl_over_arducopter_leaves_the_vehicle_to_its_own_failsafe(tmp_path):
    out = _kill_in_flight("ardupilot", tmp_path)
    assert out["ctl_terminal"] and "SYSID_MYGCS" in out["ctl_terminal"][0], out  # uav-ctl arranged it
    _check_takeover("ardupilot", out)


@requires_px4
def test_killing_uav_ctl_over_px4_leaves_the_vehicle_to_its_own_failsafe(tmp_path):
    out = _kill_in_flight("px4", tmp_path)
    _check_takeover("px4", out)
