"""The model-free learner in flight (in process, the signals MAVLink carries), on plants that are not
the model the controller was given; checked against the GARE of the plant actually flown, derived
from the plant's vehicle file or identified from the flight's truth (tools.ground_truth)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.games import NominalModel
from controller.gare import relative_error, solve_gare
from controller.learning.learner import LearnerConfig, LearnerStatus
from controller.reference import FigureEight
from controller.tracking import ControllerConfig, GameTheoreticController
from sitl_sim.vehicle import load_vehicle
from tools.ground_truth import flown_games
from tools.harness import fly

NOMINAL = load_vehicle()


def plant(inertia=1.0, rot_drag=1.0, mass=1.0):
    b = NOMINAL.body
    body = dataclasses.replace(b, mass=b.mass * mass, inertia=tuple(np.array(b.inertia) * inertia),
                               drag_rotational=tuple(np.array(b.drag_rotational) * rot_drag))
    return dataclasses.replace(NOMINAL, body=body)


def controller(vehicle, believed=NOMINAL, v_estimate="model-free", gains=None, seed=0):
    cfg = ControllerConfig(seed=seed, thrust_max=vehicle.thrust_max, torque_max=tuple(vehicle.torque_max),
                           learner=LearnerConfig(v_estimate=v_estimate))
    return GameTheoreticController(NominalModel.from_vehicle(believed), FigureEight(), cfg, gains=gains)


@pytest.fixture(scope="module")
def heavy_inertia():
    """Inertia x1.3 with rotational drag x5, the paper scenario (its disturbance windows included)."""
    veh = plant(1.3, 5.0)
    ctrl = controller(veh)
    return veh, ctrl, fly(ctrl, duration=110.0, vehicle=veh)


def test_both_games_are_learned_to_the_flown_plants_gare_not_the_nominal_one(heavy_inertia):
    veh, ctrl, log = heavy_inertia
    truth = flown_games(veh, NOMINAL)
    nominal_att = solve_gare(ctrl.games[1])
    assert relative_error(nominal_att.P, solve_gare(truth[1]).P) > 0.10  # what a model-based learner returns
    for i, lr in enumerate(ctrl.learners):
        sol = solve_gare(truth[i])
        assert lr.status is LearnerStatus.LEARNED, lr.describe()
        it = lr.history[-1]
        assert relative_error(it.P(ctrl.bases), sol.P) < 2e-3
        assert relative_error(it.K, sol.K) < 2e-3
        assert np.allclose(ctrl.K[i], it.K)
    # learned through the disturbance windows, not waiting them out: the blocks the disturbance switched in
    # were left out, the blocks it acted over steadily kept with an input of their own, and both games were
    # validated before the second window (37.5 s; the calm gate's learner took 81 s here)
    assert all(lr.gated_windows == 0 and lr.outlier_rows > 0 for lr in ctrl.learners)
    assert any(lr.own_input_rows > 0 for lr in ctrl.learners)
    assert all(log.learned[:, i].any() and log.t[np.argmax(log.learned[:, i])] < 37.5 for i in range(2))


def test_the_identified_linearisation_agrees_with_the_derived_game(heavy_inertia):
    veh, ctrl, log = heavy_inertia
    derived = flown_games(veh, NOMINAL)
    identified = log.identified_games(veh, NOMINAL)
    for d, ide in zip(derived, identified):
        assert ide.fit < 5e-3  # the paper plant is linear in these coordinates (the rest is the quadrature)
        assert relative_error(solve_gare(ide.game).P, solve_gare(d).P) < 2e-3


def test_the_nominal_estimate_returns_the_nominal_game_whatever_the_plant():
    """The identity the model-free learner replaces: v through the nominal model makes every window
    satisfy the nominal dynamics, so the answer is the nominal GARE, 12 % from the plant's."""
    veh = plant(1.3, 5.0)
    ctrl = controller(veh, v_estimate="nominal")
    fly(ctrl, duration=40.0, vehicle=veh)
    lr = ctrl.learners[1]
    assert lr.status is LearnerStatus.LEARNED
    P = lr.history[-1].P(ctrl.bases)
    assert relative_error(P, solve_gare(ctrl.games[1]).P) < 1e-3
    assert relative_error(P, solve_gare(flown_games(veh, NOMINAL)[1]).P) > 0.10


def test_a_heavier_vehicle_is_learned_as_it_flies():
    veh = plant(mass=1.3)
    ctrl = controller(veh)
    fly(ctrl, duration=110.0, vehicle=veh)
    sol = solve_gare(flown_games(veh, NOMINAL)[0])
    assert relative_error(solve_gare(ctrl.games[0]).P, sol.P) > 0.2
    lr = ctrl.learners[0]
    assert lr.status is LearnerStatus.LEARNED, lr.describe()
    assert relative_error(lr.history[-1].P(ctrl.bases), sol.P) < 2e-3


def test_a_wildly_wrong_vehicle_file_changes_nothing_the_learner_sees():
    """Inertia x4 and drags x0.1 in the file the controller reads; the behaviour gains given outright
    (they are a design choice, not the learner's): the flight and the learned weights are identical."""
    veh = plant(1.3, 5.0)
    wrong = dataclasses.replace(NOMINAL, body=dataclasses.replace(
        NOMINAL.body, inertia=tuple(4.0 * np.array(NOMINAL.body.inertia)),
        drag_rotational=tuple(0.1 * np.array(NOMINAL.body.drag_rotational)),
        drag_translational=tuple(0.1 * np.array(NOMINAL.body.drag_translational))))
    right = controller(veh)
    gains = right.K_behaviour
    runs = []
    for believed in (NOMINAL, wrong):
        ctrl = controller(veh, believed=believed, gains=gains)
        log = fly(ctrl, duration=90.0, vehicle=veh)
        runs.append((ctrl, log))
    (a, la), (b, lb) = runs
    assert np.array_equal(la.xi2, lb.xi2) and la.metrics.J1 == lb.metrics.J1
    for la_, lb_ in zip(a.learners, b.learners):
        assert la_.history and len(la_.history) == len(lb_.history)
        for x, y in zip(la_.history, lb_.history):
            assert np.array_equal(x.Wc, y.Wc) and np.array_equal(x.Wa, y.Wa)


@pytest.mark.parametrize("shape", ["inertia", "lag"])
def test_the_rigid_body_is_learned_to_its_linearisation(shape):
    """The rigid body (rotor lag, body torques, gyroscopic terms) is not exactly the paper's linear game:
    its truth is its linearisation at hover, derived from its vehicle file (tests/oracles.py) and
    identified from the flight (the rotors' thrust and torque, the known Euler-angle terms fitted
    beside the attitude game). The learner finds the rotors' lag from the data and, with
    ``attitude_terms = "euler-exact"``, learns every Euler-angle term's coefficient as a nuisance: both
    games within 0.1 % (measured 0.003-0.02 %; with the eight products of "euler-rigid" the attitude
    game was 0.4-1.6 % off, without terms 1.5-2.5 %)."""
    from controller.learning.learner import ModelFreeSettings
    from tests.oracles import gare, matrices

    if shape == "inertia":
        veh = plant(1.3, 5.0)
    else:  # motor lag 0.05 s instead of 0.02 s
        veh = dataclasses.replace(NOMINAL, rotors=dataclasses.replace(NOMINAL.rotors, time_constant=0.05))
    cfg = ControllerConfig(thrust_max=veh.thrust_max, torque_max=tuple(veh.torque_max),
                           learner=LearnerConfig(v_estimate="model-free",
                                                 model_free=ModelFreeSettings(attitude_terms="euler-exact")))
    ctrl = GameTheoreticController(NominalModel.from_vehicle(NOMINAL), FigureEight(), cfg)
    log = fly(ctrl, model="rigid", scenario="calm", duration=120.0, vehicle=veh)
    ident = log.identified_games(veh, NOMINAL, attitude_terms="euler-exact")
    assert [lag.tau for lag in ctrl.lags][0] == veh.rotors.time_constant  # found exactly on the grid
    for i, (lr, game) in enumerate(zip(ctrl.learners, ("position", "attitude"))):
        assert lr.status is LearnerStatus.LEARNED, lr.describe()
        P = lr.history[-1].P(ctrl.bases)
        assert relative_error(P, solve_gare(ident[i].game).P) < 1e-3, game
        assert relative_error(P, gare(*matrices(veh.body, game))[0]) < 1e-3, game


def test_with_the_attitude_learner_disabled_the_position_game_is_still_learned():
    # uav-ctl disables the attitude learner when the autopilot closes that loop (ArduPilot, PX4): the calm
    # gate then judges on the position game alone (it waited for attitude blocks that never came: 0 windows)
    veh = plant(1.3, 5.0)
    ctrl = controller(veh)
    ctrl.learners[1].status = LearnerStatus.DISABLED
    fly(ctrl, scenario="calm", duration=90.0, vehicle=veh)
    lr = ctrl.learners[0]
    assert lr.status is LearnerStatus.LEARNED, lr.describe()
    assert relative_error(lr.history[-1].P(ctrl.bases), solve_gare(flown_games(veh, NOMINAL)[0]).P) < 0.02


def test_iv_position_gives_the_position_game_instruments_and_the_attitude_game_least_squares():
    from controller.learning.learner import ModelFreeSettings

    cfg = ControllerConfig(learner=LearnerConfig(v_estimate="model-free",
                                                 model_free=ModelFreeSettings(estimator="iv-position")))
    ctrl = GameTheoreticController(NominalModel.from_vehicle(load_vehicle()), FigureEight(), cfg)
    assert [lr.iv for lr in ctrl.learners] == [True, False]
    # the instruments know every tone the controller injects: both games' explorations (3 axes x 6 each)
    assert len(ctrl.learners[0].probe_freqs) == 36


def test_the_model_free_learners_take_no_data_until_the_vehicle_has_left_the_ground():
    """On the ground thrust moves nothing: the learners start once the vehicle is 1 m from where it began."""
    from controller.tracking import LEFT_GROUND_M, Telemetry

    ctrl = controller(NOMINAL)
    still = dict(velocity=np.zeros(3), euler=np.zeros(3), body_rates=np.zeros(3))
    for k in range(300):  # 3 s sitting still, then 3 cm further each tick
        z = 0.0 if k < 150 else 0.03 * (k - 150)
        ctrl.tick(Telemetry(0.01 * k, np.array([0.0, 0.0, z]), **still))
        took = ctrl.airborne_at is not None
        assert bool(ctrl.learner_inputs) == took, k  # nothing ingested before, both games after
        assert took == (z > LEFT_GROUND_M), k
    assert ctrl.airborne_at == pytest.approx(0.01 * (150 + int(LEFT_GROUND_M / 0.03) + 1))
