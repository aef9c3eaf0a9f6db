"""``uav-replay truth``: a flight judged against its vehicle's ground truth, as on PX4 SIH
(docs/real-autopilots.md), here against our SITL's PX4 personality, which sends the truth in
HIL_STATE_QUATERNION as SIH does (no time_usec: put on the vehicle's clock by arrival). Oracles: the
vehicle file the SITL flies (drag over mass, the thrust mapping), and a perfect estimator's flight."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from sitl_sim.sensors import load_sensors
from sitl_sim.vehicle import load_vehicle
from tests.sitl_pair import BIN, fly_against_sitl, udp_link

VEHICLE = Path(__file__).resolve().parents[2] / "sitl_sim" / "vehicles" / "px4_sih_quadx.toml"


def _judged(tmp_path: Path, sensors: str) -> dict:
    link, connect = udp_link()
    log, rep = tmp_path / f"{sensors}.mcap", tmp_path / f"{sensors}.json"
    fly_against_sitl(["--firmware", "px4", "--stock-params", "--vehicle", str(VEHICLE), "--sensors", sensors,
                      "--scenario", "calm", "--lockstep", "--duration", "60", *link, "--quiet"],
                     ["--connect", connect, "--duration", "40", "--controller", "r3f2-irl", "--vehicle", str(VEHICLE),
                      "--no-zenoh", "--quiet", "--log", str(log), "--log-stream", "HIL_STATE_QUATERNION:50"])
    res = subprocess.run([str(BIN / "uav-replay"), "truth", str(log), "--json", str(rep)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "judged against the vehicle's ground truth" in res.stdout and "from that model's GARE" in res.stdout
    return json.loads(rep.read_text())


@pytest.fixture(scope="module")
def judged(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("truth")
    return {s: _judged(tmp, s) for s in ("none", "ekf-typical")}


def test_the_model_identified_from_the_truth_is_the_vehicle_flown(judged):
    body = load_vehicle(VEHICLE).body
    for rep in judged.values():
        ident = rep["identified"]
        for a, k in zip(ident["A22"], body.drag_translational):
            # first-order drag, world frame (to 15 %: the autopilot's attitude loop and the rotors' 50-ms lag are not
            # in the 2-state model; a perfect estimator's flight read -0.90 on x)
            assert a == pytest.approx(-k / body.mass, rel=0.15), ident
        for b in ident["B"]:
            # the companion's thrust mapping of the file, to 10 %: with the truth's thrust axis in the input, whose
            # samples are put on the vehicle's clock by arrival, the same lockstep flight read 0.97-1.05 (perfect
            # estimator) and 0.995-1.083 (ekf-typical) over four runs each
            assert b == pytest.approx(1.0, rel=0.10), ident
        assert max(ident["fits"]) < 0.3, ident


def test_the_estimators_errors_are_measured_against_the_truth(judged):
    perfect, ekf = judged["none"], judged["ekf-typical"]
    # a perfect estimator: only the truth's cm/s and the arrival mapping are left, in every band
    assert max(max(row) for row in perfect["velocity_error_rms"]) < 0.01, perfect["velocity_error_rms"]
    # ekf-typical's errors stand out above the motion's band, and the motion stands above them below it
    assert min(ekf["velocity_error_rms"][-1]) > 0.015, ekf["velocity_error_rms"]
    assert min(ekf["truth_velocity_rms"][1]) > 3 * max(ekf["velocity_error_rms"][1]), ekf
    for rep in judged.values():
        assert rep["learner"]["P_vs_truth_identified"] < 0.1, rep["learner"]


def test_the_thrust_axis_flown_on_is_measured_against_the_truth(judged):
    perfect, ekf = judged["none"], judged["ekf-typical"]
    # a perfect estimator's attitude is the truth's: what is left is interpolation between 50-Hz samples
    assert max(max(row) for row in perfect["thrust_axis_error_rms"]) < 1e-4, perfect["thrust_axis_error_rms"]
    # ekf-typical's tilt error is its drift's (σ 0.3°, τ 20 s: a 40-s flight sees part of it)
    sigma = load_sensors("ekf-typical").attitude_drift
    for k in range(2):
        total = sum(row[k] ** 2 for row in ekf["thrust_axis_error_rms"]) ** 0.5
        assert 0.1 * sigma < total < 1.5 * sigma, (k, total, sigma)


def test_the_learner_relearned_on_the_truth_is_judged_beside_the_flown_one(judged):
    """The same flight's position learner fed the truth's signals: with a perfect estimator they are what
    it flew on (to the truth's cm/s and mm), so its P is the flown one's; with ekf-typical's errors gone
    it is closer to the truth-identified GARE than the flown learner's."""
    perfect, ekf = judged["none"], judged["ekf-typical"]
    for name in ("position and velocity", "position, velocity and thrust axis"):
        again = perfect["relearned_on_truth"][name]
        assert again["P_vs_truth_identified"] == pytest.approx(perfect["learner"]["P_vs_truth_identified"], abs=0.005)
        assert again["iterations"] > 0 and again["status"] in ("learned", "iterating", "collecting")
    both = ekf["relearned_on_truth"]["position, velocity and thrust axis"]
    assert both["P_vs_truth_identified"] < 0.6 * ekf["learner"]["P_vs_truth_identified"], ekf


def test_a_log_without_truth_says_how_to_get_it(tmp_path):
    log = tmp_path / "plain.mcap"
    res = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--duration", "3", "--log", str(log)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    res = subprocess.run([str(BIN / "uav-replay"), "truth", str(log)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--log-stream HIL_STATE_QUATERNION" in res.stderr, res.stderr
