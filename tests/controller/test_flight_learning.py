"""Learning in the nonlinear paper flight (in process, the signals MAVLink carries), checked
against the exact GARE solution of SPEC §5."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.games import NominalModel
from controller.gare import relative_error, solve_gare
from controller.learning.bases import P_to_critic_weights
from controller.learning.learner import LearnerConfig, LearnerStatus
from controller.reference import FigureEight
from controller.tracking import ControllerConfig, GameTheoreticController
from sitl_sim.vehicle import load_vehicle
from tests.oracles import gare, matrices
from tests.oracles import relative_error as oracle_error
from tools.harness import fly

VEHICLE = load_vehicle()


def _controller(**kw) -> GameTheoreticController:
    learner = kw.pop("learner", LearnerConfig())
    cfg = ControllerConfig(thrust_max=VEHICLE.thrust_max, torque_max=tuple(VEHICLE.torque_max), learner=learner, **kw)
    return GameTheoreticController(NominalModel.from_vehicle(VEHICLE), FigureEight(), cfg)


@pytest.fixture(scope="module")
def flight():
    ctrl = _controller()
    log = fly(ctrl, duration=30.0)
    return ctrl, log


@pytest.mark.parametrize("i", [0, 1], ids=["position", "attitude"])
def test_both_games_learn_the_gare_solution_in_flight(flight, i):
    ctrl, log = flight
    lr = ctrl.learners[i]
    sol = solve_gare(lr.game)
    assert lr.status is LearnerStatus.LEARNED, lr.describe()
    assert len(lr.history) <= 10
    it = lr.history[-1]
    assert relative_error(it.P(ctrl.bases), sol.P) < 0.02
    assert relative_error(it.K, sol.K) < 0.02
    # the first iteration starts from the behaviour gain, far from the answer: learning did the work
    assert relative_error(lr.history[0].K, sol.K) > 0.05
    # the data are consistent: the exact solution leaves (almost) no Bellman residual
    assert lr.residual_at(P_to_critic_weights(ctrl.bases.critic, sol.P), -sol.K.T, sol.L.T) < 1e-4
    assert np.allclose(ctrl.K[i], it.K)


def test_the_policy_switches_mid_flight_after_validation(flight):
    ctrl, log = flight
    learned = log.learned
    assert not learned[0].any() and learned[-1].all()
    t_switch = log.t[np.argmax(learned.all(axis=1))]
    assert 20.0 <= t_switch < 30.0  # 200 windows of 0.1 s, then a few iterations
    assert not any(e.active for e in ctrl.exploration)
    # the in-flight watch measured the learned gains well inside its limit (4x the behaviour policy's
    # worst recent second; measured 1.8 and 0.75 in the paper's disturbance window)
    print("peak ratios", [m.peak_ratio for m in ctrl.monitors])
    assert all(0.3 < m.peak_ratio < 0.5 * m.cfg.factor for m in ctrl.monitors)


def test_without_exploration_the_behaviour_policy_is_kept_and_the_learner_says_why():
    ctrl = _controller(explore_position=0.0, explore_attitude=0.0, learner=LearnerConfig(min_windows=100))
    log = fly(ctrl, duration=14.0)
    for lr in ctrl.learners:
        # ũ = u - û is identically zero at j = 0: the rows are rank-deficient, so it waits and says so
        assert lr.status is LearnerStatus.COLLECTING and not lr.history and lr.gain is None
        assert "excitation" in lr.describe() and lr.excitation < 1e-7
    assert not log.learned.any()
    for i in range(2):
        assert np.allclose(ctrl.K[i], ctrl.K_behaviour[i])


def test_learning_never_does_more_than_its_slice_per_tick():
    ctrl = _controller(learner=LearnerConfig(rows_per_tick=7))
    lr = ctrl.learners[0]
    calls = []
    orig = lr._work

    def counting():
        solver = lr._solver
        before = solver.k if solver is not None and hasattr(solver, "k") else 0
        out = orig()
        after = lr._solver.k if lr._solver is not None and hasattr(lr._solver, "k") else None
        if after is not None:
            calls.append(after - before)
        return out

    lr._work = counting
    fly(ctrl, duration=22.0)
    assert len(calls) > 50 and max(calls) <= 7


def test_uav_learn_writes_the_per_game_layout(tmp_path):
    out = tmp_path / "learn.json"
    exe = Path(sys.executable).parent / "uav-learn"
    # the default learner (model-free) through the first disturbance window: validated at 26 s
    res = subprocess.run([str(exe), "--duration", "30", "--json", str(out), "--quiet"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    d = json.loads(out.read_text())
    for game in ("position", "attitude"):
        g = d[game]
        assert np.array(g["P"]).shape == (6, 6) and np.array(g["K"]).shape == (3, 6) and np.array(g["L"]).shape == (3, 6)
        assert 1 <= g["iterations"] <= 10 and len(g["history"]) == g["iterations"]
        # against the GARE of the plant flown (in process: the vehicle file's own), solved here; the
        # error the tool reports must be that error
        P, K, _ = gare(*matrices(VEHICLE.body, game))
        err = {"P": oracle_error(g["P"], P), "K": oracle_error(g["K"], K)}
        assert err["P"] < 0.02 and err["K"] < 0.02 and g["learning_s"] > 0, err
        assert g["error_vs_gare"]["P"] == pytest.approx(err["P"], abs=1e-9)
        assert g["error_vs_gare"]["K"] == pytest.approx(err["K"], abs=1e-9)
    assert d["metrics"]["J1"] > 0


def test_uav_compare_and_uav_plot_write_what_they_say(tmp_path):
    bindir = Path(sys.executable).parent
    out = tmp_path / "cmp.json"
    res = subprocess.run([str(bindir / "uav-compare"), "--controllers", "r3f2-irl,gd-rl,pid", "--duration", "25",
                          "--v-estimate", "nominal",
                          "--json", str(out), "--jobs", "2"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    d = json.loads(out.read_text())
    names = [c["name"] for c in d["controllers"]]
    assert names == ["r3f2-irl/paper", "gd-rl/paper", "pid"]  # the paper's learner, named for it
    for c in d["controllers"]:
        for key in ("J1", "J2", "rms_pos", "rms_pos_after_10s", "max_pos_after_10s", "rms_yaw", "compute_per_tick_us"):
            assert np.isfinite(c[key])
    assert "paper J1" in res.stdout and "r3f2-irl/paper" in res.stdout and "[3/3]" in res.stderr
    assert all(c["position"]["status"] for c in d["controllers"][:2])
    row = next(line for line in res.stdout.splitlines() if line.startswith("r3f2-irl/paper"))
    assert " 7.678 " in row and " 0.0582 " in row  # the paper's Table 2 beside the paper's learner
    res = subprocess.run([str(bindir / "uav-plot"), "--controllers", "r3f2-irl", "--duration", "27", "--out",
                          str(tmp_path / "plots")], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    for name in ("xy.png", "path3d.png", "errors.png", "states_r3f2-irl.png", "convergence_r3f2-irl.png"):
        f = tmp_path / "plots" / name
        assert f.exists() and f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
