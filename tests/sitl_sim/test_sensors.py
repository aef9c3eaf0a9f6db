"""Estimator-output errors (``--sensors``): seeded, sized as their presets say, consistent, and safe
for lockstep (a lost sample steps the vehicle on; a jittered stamp is the one a setpoint answers)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sitl_sim.plant import VehicleState
from sitl_sim.sensors import PRESETS, SensorFileError, SensorModel, Sensors, load_sensors

BIN = Path(sys.executable).parent


def _still() -> VehicleState:
    z = np.zeros(3)
    return VehicleState(0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]), z, z, z, z, False, 0.0)


def _errors(model: SensorModel, n: int = 60000, seed: int = 0):
    s = Sensors(model, 0.01, seed)
    st = _still()
    rows, stamps = [], []
    for k in range(n):
        m = s.measure(st, 10 * k)
        if m is not None:
            rows.append(np.concatenate([m.state.euler, m.state.body_rates, m.state.position, m.state.velocity]))
            stamps.append(m.time_ms - 10 * k)
    return np.array(rows), np.array(stamps), s


def test_none_is_the_truth_and_every_preset_is_seeded():
    st = _still()
    assert Sensors(PRESETS["none"], 0.01).measure(st, 40).state is st
    a, _, _ = _errors(PRESETS["ekf-typical"], 2000, seed=3)
    b, _, _ = _errors(PRESETS["ekf-typical"], 2000, seed=3)
    c, _, _ = _errors(PRESETS["ekf-typical"], 2000, seed=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("name, att, rate, vel", [("ekf-good", (0.001, 0.004), (0.002, 0.004), (0.007, 0.02)),
                                                   ("ekf-typical", (0.003, 0.012), (0.008, 0.013), (0.02, 0.05)),
                                                   ("ekf-poor", (0.01, 0.04), (0.025, 0.04), (0.07, 0.16))])
def test_presets_have_the_sizes_their_documentation_gives(name, att, rate, vel):
    e, stamps, s = _errors(PRESETS[name])
    rms = [float(np.sqrt(np.mean(e[:, i:i + 3] ** 2))) for i in (0, 3, 9)]
    for value, (lo, hi) in zip(rms, (att, rate, vel)):
        assert lo < value < hi, (name, rms)
    assert s.lost / s.samples == pytest.approx(PRESETS[name].drop, abs=3 * np.sqrt(PRESETS[name].drop / s.samples) + 1e-4)
    assert np.all(np.abs(stamps) <= 4)  # jitter in whole ms, under half a period: stamps stay in order


def test_the_angle_error_is_smooth_as_an_estimators_is():
    """The drift is the integral of rate noise and a second-order process: its second differences are
    far below its size (a first-order random walk per sample would not be)."""
    e, _, _ = _errors(SensorModel("drift", attitude_drift=0.005, attitude_tau=20.0), 20000)
    d2 = np.diff(e[:, 0], 2)
    assert np.std(e[:, 0]) > 0.002 and np.std(d2) < 1e-6


def test_sensor_files_and_their_errors(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\nrate_white = 0.02\ndrop = 0.01\n')
    m = load_sensors(str(f))
    assert m.name == "mine" and m.rate_white == 0.02 and m.drop == 0.01 and m.velocity_gm == 0.0
    assert load_sensors(PRESETS["ekf-good"].to_toml() and "ekf-good") == PRESETS["ekf-good"]
    f.write_text("rate_noise = 0.02\n")
    with pytest.raises(SensorFileError, match="unknown key"):
        load_sensors(str(f))
    f.write_text("rate_white = -1\n")
    with pytest.raises(SensorFileError, match=">= 0"):
        load_sensors(str(f))
    with pytest.raises(SensorFileError, match="unknown sensor preset"):
        load_sensors("ekf-perfect")
    f.write_text('base = "ekf-typical"\nvelocity_gm = 0.0\n')  # a preset with one error switched off
    m = load_sensors(str(f))
    assert m == replace(PRESETS["ekf-typical"], name="mine", velocity_gm=0.0)
    f.write_text('base = "ekf-perfect"\n')
    with pytest.raises(SensorFileError, match="not a preset"):
        load_sensors(str(f))


def _two_flights(tmp_path, model_toml: str) -> tuple[dict, dict]:
    sens = tmp_path / "sensors.toml"
    sens.write_text(model_toml)
    outs = []
    for k in range(2):
        out = tmp_path / f"f{k}.json"
        res = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--no-log", "--duration", "12",
                              "--sensors", str(sens), "--json", str(out)], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        outs.append(json.loads(out.read_text()))
    return outs[0], outs[1]


def test_a_lockstep_flight_with_estimator_errors_is_deterministic(tmp_path):
    a, b = _two_flights(tmp_path, PRESETS["ekf-good"].to_toml().replace("drop = 0.0005", "drop = 0.0"))
    assert (a["J1"], a["J2"], a["ticks"]) == (b["J1"], b["J2"], b["ticks"]), (a.get("sitl"), b.get("sitl"))


def test_a_lockstep_flight_never_waits_for_a_lost_sample(tmp_path):
    a, b = _two_flights(tmp_path, PRESETS["ekf-good"].to_toml().replace("drop = 0.0005", "drop = 0.02"))
    for f in (a, b):  # about 2 % of the samples never arrived, and nothing waited for them
        assert f["exit_reason"] == "duration reached" and 0.95 * 1200 < f["ticks"] < 1190
    # and the flight is the same to the last digit: the errors (and losses) run from the scenario's start,
    # so the steps the vehicle free-ran while the companion started (0-22 measured) no longer shift them
    # (J1 differed in the last digits in about one pair of flights in four before, with and without losses)
    assert (a["J1"], a["J2"], a["ticks"]) == (b["J1"], b["J2"], b["ticks"])
