"""The model-free learner over MAVLink: two processes in lockstep, an off-nominal plant, the learned
games against the plant's own GARE, and "no model" proven on the logged data."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_sim.vehicle import load_vehicle
from tests.oracles import (
    gare,
    logged_iterations,
    matrices,
    relative_error,
    same_iterations,
)

BIN = Path(sys.executable).parent
NOMINAL = Path(__file__).resolve().parents[2] / "sitl_sim" / "vehicles" / "paper_quad.toml"


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mf")
    base = load_vehicle()
    plant = base.to_toml().replace("inertia = [0.16, 0.16, 0.32]", "inertia = [0.208, 0.208, 0.416]") \
        .replace("drag_rotational = [0.015, 0.015, 0.015]", "drag_rotational = [0.075, 0.075, 0.075]")
    assert plant != base.to_toml()
    (tmp / "plant.toml").write_text(plant)
    # wildly wrong for a model-based learner: mass x1.5, inertia x5, no rotational drag at all
    wrong = base.to_toml().replace("mass = 2.33", "mass = 3.5").replace("inertia = [0.16, 0.16, 0.32]", "inertia = [0.8, 0.8, 1.6]") \
        .replace("drag_rotational = [0.015, 0.015, 0.015]", "drag_rotational = [0.0, 0.0, 0.0]")
    (tmp / "wrong.toml").write_text(wrong)
    log, out = tmp / "mf.mcap", tmp / "fly.json"
    res = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--scenario", "calm", "--duration", "80",
                          "--vehicle", str(tmp / "plant.toml"), "--nominal", str(NOMINAL),
                          "--log", str(log), "--json", str(out)],  # the default learner: model-free
                         capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr
    return tmp, log, json.loads(out.read_text())


def test_both_games_learned_over_mavlink_to_the_flown_plants_gare(flight):
    tmp, _, d = flight
    plant, nominal = load_vehicle(tmp / "plant.toml"), load_vehicle(NOMINAL)
    # the plant differs from the nominal file only in inertia and rotational drag: the companion's
    # normalised thrust and torque mean the same newtons on both (β = 1, s_τ = 1 in tests/oracles.py)
    assert (plant.body.mass, plant.thrust_max, list(plant.torque_max)) == \
        (nominal.body.mass, nominal.thrust_max, list(nominal.torque_max))
    for g in ("position", "attitude"):
        assert d[g]["status"] == "learned" and d[g]["v_estimate"] == "model-free", d[g]["status_text"]
        # against the flown plant's GARE, solved here; the tool reports that error
        P, K, _ = gare(*matrices(plant.body, g))
        err = {"P": relative_error(d[g]["P"], P), "K": relative_error(d[g]["K"], K)}
        assert err["P"] < 0.002 and err["K"] < 0.002, (g, err)
        assert d[g]["error_vs_flown"]["P"] == pytest.approx(err["P"], abs=1e-9)
        assert d[g]["error_vs_flown"]["K"] == pytest.approx(err["K"], abs=1e-9)
    # the nominal model's attitude game is 12 % from the plant's: what the nominal estimate returns
    P_nominal, _, _ = gare(*matrices(nominal.body, "attitude"))
    err = relative_error(d["attitude"]["P"], P_nominal)
    assert err > 0.10 and d["attitude"]["error_vs_nominal"]["P"] == pytest.approx(err, abs=1e-9)


def _relearned(log: Path, out: Path, extra: list[str]) -> dict:
    """``uav-replay relearn`` of a flight log (``extra``: e.g. another vehicle file to believe)."""
    res = subprocess.run([str(BIN / "uav-replay"), "relearn", str(log), "--json", str(out), *extra],
                         capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text())


def test_the_same_data_and_a_wildly_wrong_vehicle_file_give_the_same_weights(flight):
    tmp, log, _ = flight
    flown = logged_iterations(log)
    for extra in ([], ["--vehicle", str(tmp / "wrong.toml")]):
        r = _relearned(log, tmp / "relearn.json", extra)
        for g in ("position", "attitude"):
            # bit for bit, every iteration and every quantity of it (P, K, L, W_c, the nuisance weights
            # N and b, step, residual, windows), compared here with what the flight logged
            assert len(flown[g]) >= 2 and same_iterations(r[g]["history"], flown[g]), (extra, g)
            assert r[g]["identical_to_flight"] is True, (extra, g)  # and the tool says so
            assert r[g]["v_estimate"] == "model-free"


def test_the_check_would_see_a_learner_that_reads_the_vehicle_file(tmp_path, flight):
    """The nominal-estimate learner does read it: relearned believing the wrong file, it differs."""
    tmp, _, _ = flight
    log = tmp_path / "nominal.mcap"
    res = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--duration", "25", "--learner", "paper",
                          "--log", str(log)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    out = tmp_path / "r.json"
    res = subprocess.run([str(BIN / "uav-replay"), "relearn", str(log), "--json", str(out), "--vehicle",
                          str(tmp / "wrong.toml")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    r = json.loads(out.read_text())
    flown = logged_iterations(log)
    assert len(flown["attitude"]) >= 2 and not same_iterations(r["attitude"]["history"], flown["attitude"])
    assert r["attitude"]["identical_to_flight"] is False and r["attitude"]["v_estimate"] == "nominal"


def test_the_rigid_body_over_mavlink_lag_found_both_games_learned_and_relearned_bit_for_bit(flight, tmp_path):
    """The rigid body's rotors lag their command (20 ms in the vehicle file, which only the SITL reads):
    the learners find that from the data and start their windows afresh; ``--learner model-free-rigid``
    learns the attitude game's Euler-angle products as nuisances. Both games within 1 % of the body's
    linearisation at hover (derived here from the plant's file: mass x 1.3, so the companion's thrust does
    1/1.3 of what it believes); fed the raw command, position was 4.3 % off. The restarts are logged, and
    relearn repeats them bit for bit, believing the flight's vehicle file or a wildly wrong one."""
    base = load_vehicle()
    plant = base.to_toml().replace("mass = 2.33", "mass = 3.029")
    assert plant != base.to_toml()
    log = tmp_path / "rigid.mcap"
    d, body = _fly_plant(tmp_path, plant, "--scenario", "calm", "--duration", "110", "--model", "rigid",
                         "--learner", "model-free-rigid", "--log", str(log))
    for g, err in _learned_against_flown(d, body, base).items():
        assert err["P"] < 0.01, (g, err)
    from bridge.mcap_log import read_log

    with read_log(str(log)) as reader:
        restarts = {c.topic: json.loads(m.data)["why"] for _, c, m in reader.iter_messages() if c.topic.endswith("/restart")}
    assert set(restarts) == {"/learner/position/restart", "/learner/attitude/restart"}, restarts
    assert "input lag 20.0 ms" in restarts["/learner/position/restart"]
    flown = logged_iterations(log)
    wrong = flight[0] / "wrong.toml"
    for extra in ([], ["--vehicle", str(wrong)]):
        again = _relearned(log, tmp_path / "relearn.json", extra)
        for g in ("position", "attitude"):
            assert again[g]["identical_to_flight"] is True and same_iterations(again[g]["history"], flown[g]), (extra, g)


def test_the_default_learner_learns_through_the_paper_disturbance_over_mavlink(tmp_path):
    """The paper scenario, its first disturbance window (18.75-25 s) inside the data, on a plant whose axes
    differ (inertia and rotational drag per axis, mass x1.2) while the companion believes the paper's file:
    both games validated before the second window (37.5 s; 36 s flown) and within 0.1 % of the flown
    plant's GARE (solved here; with the calm gate of before, `disturbance = "gate"`, both were still collecting)."""
    base = load_vehicle()
    plant = base.to_toml().replace("mass = 2.33", "mass = 2.796") \
        .replace("inertia = [0.16, 0.16, 0.32]", "inertia = [0.12, 0.2, 0.38]") \
        .replace("drag_rotational = [0.015, 0.015, 0.015]", "drag_rotational = [0.06, 0.03, 0.08]")
    assert plant.count("0.12, 0.2, 0.38") == 1 and plant.count("0.06, 0.03, 0.08") == 1 and "2.796" in plant
    d, body = _fly_plant(tmp_path, plant, "--scenario", "paper", "--duration", "36", "--v-estimate", "model-free")
    for g, err in _learned_against_flown(d, body, base).items():
        assert err["P"] < 1e-3 and err["K"] < 1e-3, (g, err)


def _fly_plant(tmp_path: Path, plant: str, *args: str):  # noqa: ANN202 - (uav-fly's JSON, the plant's body)
    """uav-fly (lockstep, two processes) of the vehicle file text ``plant`` while the companion believes the
    paper's file, with ``args``; its JSON summary and the flown body."""
    (tmp_path / "plant.toml").write_text(plant)
    out = tmp_path / "fly.json"
    res = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--vehicle", str(tmp_path / "plant.toml"),
                          "--nominal", str(NOMINAL), *args, "--json", str(out)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text()), load_vehicle(tmp_path / "plant.toml").body


def _learned_against_flown(d: dict, body, base) -> dict:  # noqa: ANN001
    """Each game learned, and its P and K errors against the flown body's GARE, solved here (the companion's
    thrust does base mass / body mass of what it believes)."""
    out = {}
    for g in ("position", "attitude"):
        assert d[g]["status"] == "learned", d[g]["status_text"]
        P, K, _ = gare(*matrices(body, g, beta=base.body.mass / body.mass))
        out[g] = {"P": relative_error(d[g]["P"], P), "K": relative_error(d[g]["K"], K)}
    return out
