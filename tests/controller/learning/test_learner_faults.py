"""Learner faults never reach the actuators: samples that are not finite are refused, a huge
disturbance leaves either the exact GARE gain or the behaviour gain in use, and a learned gain that
misbehaves on the plant is given up for the behaviour gain while the flight goes on."""

from __future__ import annotations

import numpy as np
import pytest

from controller.gain_monitor import GainMonitor, MonitorConfig
from controller.games import NominalModel
from controller.gare import relative_error, solve_gare
from controller.learning.learner import LearnerStatus
from controller.reference import FigureEight
from controller.tracking import ControllerConfig, GameTheoreticController
from sitl_sim.vehicle import load_vehicle
from tools.fault_injection import LearnedGainFault, parse_gain_fault
from tools.harness import fly

VEHICLE = load_vehicle()


def _controller(**kw) -> GameTheoreticController:
    cfg = ControllerConfig(thrust_max=VEHICLE.thrust_max, torque_max=tuple(VEHICLE.torque_max), **kw)
    return GameTheoreticController(NominalModel.from_vehicle(VEHICLE), FigureEight(), cfg)


class _Tamper(LearnedGainFault):
    """The injected fault of ``uav-ctl --inject-gain-fault``, with a record of what followed."""

    def __init__(self, ctrl: GameTheoreticController, game: int, scale: float, row: int | None) -> None:
        super().__init__(ctrl, game, scale, row)
        self.t_reverted = None
        self.events: list[tuple[float, str]] = []

    def tick(self, tel):  # noqa: ANN001, ANN201
        out = super().tick(tel)
        self.events += [(tel.t, e) for e in self.ctrl.events]
        if self.t_injected is not None and self.t_reverted is None:
            if self.ctrl.learners[self.game].status is LearnerStatus.REVERTED:
                self.t_reverted = tel.t
        return out


@pytest.fixture(scope="module")
def clean_flight():
    ctrl = _controller()
    return ctrl, fly(ctrl, duration=45.0)


def test_a_clean_flight_keeps_its_learned_gains_and_the_watch_measures_a_real_ratio(clean_flight):
    ctrl, log = clean_flight
    assert all(lr.status is LearnerStatus.LEARNED for lr in ctrl.learners)
    # the ratio is measured, not 1 by construction (measured 1.8 position, 0.75 attitude; the limit is 4;
    # 150-s flights of r3f2-irl, -ff, model-free, paper and rigid plants: at most 1.94 and 1.51)
    peaks = [m.peak_ratio for m in ctrl.monitors]
    assert 1.2 < peaks[0] < 2.5 and 0.5 < peaks[1] < 1.0, peaks
    # the baseline is the behaviour policy's worst second after the opening transient and before the
    # switch, recomputed here from the log: 1-s blocks of its stage cost from 10 s on
    for i, (xi, u) in enumerate(((log.xi1, log.u1), (log.xi2, log.u2))):
        Q, R = ctrl.games[i].costs.Q, ctrl.games[i].costs.R
        before = ~log.learned[:, i]
        cost = np.einsum("ti,ij,tj->t", xi, Q, xi) + np.einsum("ti,ij,tj->t", u, R, u)
        blocks = [cost[k:k + 100].mean() for k in range(0, int(before.sum()) - 99, 100) if log.t[k] >= 10.0 - 1e-9]
        assert ctrl.monitors[i].baseline == pytest.approx(max(blocks), rel=1e-9)
    # the opening climb is left out: the position baseline is far below the first 5 s (the old mean
    # from t = 0 held them: 28x too loose)
    assert ctrl.monitors[0].baseline < 0.2 * (np.einsum("ti,ij,tj->t", log.xi1, ctrl.games[0].costs.Q, log.xi1)
                                              [log.t < 5.0].mean())


# (fault, revert within [s], the vehicle's largest departure from the clean flight until 2 s after the
# revert [m]), measured (paper flight, injected at 21.7 s, inside the paper's disturbance window):
# 0.12 s / 0.55 m, 0.01 / 0.15, 0.59 / 1.95, 0.01 / 0.35, 0.01 / 0.14, 0.90 / 1.85, 0.14 / 0.70, 1.48 / 1.30
FAULTS = [("attitude:-1", 0.2, 0.8), ("attitude:30", 0.05, 0.25), ("position:-1", 0.8, 2.5), ("position:3", 0.05, 0.5),
          ("attitude:3", 0.05, 0.25), ("position.x:-1", 1.2, 2.5), ("attitude.roll:-1", 0.2, 1.0),
          ("position.z:-1", 1.8, 1.8)]


@pytest.mark.parametrize("fault,t_bound,box", FAULTS, ids=[f[0] for f in FAULTS])
def test_a_learned_gain_that_misbehaves_in_flight_is_replaced_by_the_behaviour_gain(clean_flight, fault, t_bound, box):
    game, scale, row = parse_gain_fault(fault)
    ctrl = _controller()
    tamper = _Tamper(ctrl, game, scale, row)
    log = fly(tamper, duration=45.0)
    lr = ctrl.learners[game]
    assert tamper.t_injected is not None and 20.0 < tamper.t_injected < 30.0
    assert lr.status is LearnerStatus.REVERTED and lr.gain is None
    assert tamper.t_reverted - tamper.t_injected < t_bound
    assert np.array_equal(ctrl.K[game], ctrl.K_behaviour[game])
    assert "running cost" in lr.describe() and "behaviour policy restored" in lr.describe()
    assert any("restored" in e for _, e in tamper.events)  # said once, at the tick it happened
    # the excursion: the vehicle's departure from where the clean flight was, until 2 s after the revert
    _, clean = clean_flight
    span = (log.t >= tamper.t_injected) & (log.t <= tamper.t_reverted + 2.0)
    departure = np.linalg.norm(log.xi1[span, :3] - clean.xi1[span, :3], axis=1).max()
    print(f"{fault}: reverted {tamper.t_reverted - tamper.t_injected:.2f} s after, departure {departure:.2f} m")
    assert departure < box, departure
    # the flight goes on: back on the figure eight under the behaviour gain, between the paper's
    # disturbance windows (18.75-25 s and from 37.5 s on; the behaviour policy alone is within 4 cm there)
    late = (log.t > 33.0) & (log.t < 37.5)
    assert np.sqrt(np.mean(np.sum(log.xi1[late, :3] ** 2, axis=1))) < 0.05


def test_samples_that_are_not_finite_are_refused_and_learning_still_reaches_the_gare_solution():
    ctrl = _controller()
    rng = np.random.default_rng(3)
    for lr in ctrl.learners:
        orig = lr.ingest_tick

        def poisoned(t, y, yd, u, ref, ref_nodes, wrap=(), _orig=orig):  # noqa: ANN001
            if rng.random() < 0.01:  # 1 % of the samples: a NaN or an Inf somewhere
                y = np.array(y, dtype=float)
                y[rng.integers(len(y))] = rng.choice([np.nan, np.inf, -np.inf])
            _orig(t, y, yd, u, ref, ref_nodes, wrap)

        lr.ingest_tick = poisoned
    fly(ctrl, duration=32.0)
    for i, lr in enumerate(ctrl.learners):
        assert lr.rejected_samples > 10 and lr.dropped_windows >= lr.rejected_samples // 2
        m = lr.moments()
        assert all(np.all(np.isfinite(getattr(m, f))) for f in ("dphi_c", "q_int", "Maa", "Mua", "Mvd"))
        assert lr.status is LearnerStatus.LEARNED, lr.describe()
        assert relative_error(ctrl.K[i], solve_gare(lr.game).K) < 0.02


def test_a_huge_disturbance_leaves_the_gare_gain_or_the_behaviour_gain_in_use(tmp_path):
    # about the vehicle's weight (2.33 kg · 9.81 m/s²) in force and 1 N m in torque, while it learns
    t = np.arange(0.0, 40.01, 0.05)
    on = ((t > 3.0) & (t < 30.0)).astype(float)
    rows = np.column_stack([t, 20 * on * np.sin(1.3 * t), 20 * on * np.cos(0.7 * t), 10 * on * np.sin(2.1 * t),
                            on * np.sin(1.7 * t), on * np.cos(2.9 * t), 0.3 * on * np.sin(0.9 * t)])
    csv = tmp_path / "gusts.csv"
    np.savetxt(csv, rows, delimiter=",", header="t,fx,fy,fz,mx,my,mz", comments="")
    ctrl = _controller()
    log = fly(ctrl, duration=40.0, disturbance_file=str(csv))
    assert np.all(np.isfinite(log.u1)) and np.all(np.isfinite(log.u2))
    for i, lr in enumerate(ctrl.learners):
        exact = relative_error(ctrl.K[i], solve_gare(lr.game).K) < 0.02
        behaviour = np.array_equal(ctrl.K[i], ctrl.K_behaviour[i])
        assert exact or behaviour, lr.describe()
        assert exact == (lr.status is LearnerStatus.LEARNED)


def test_the_monitor_baseline_is_the_behaviour_policys_recent_cost_and_the_running_cost_starts_at_the_switch():
    m = GainMonitor(0.01, MonitorConfig(factor=3.0, tau=0.1, window=10.0, block=1.0, settle=5.0))
    for k in range(2000):  # 20 s: a costly opening transient (5 s), 2.0, a 1-s gust of 4.0 at 8 s (out of the
        t = k * 0.01  # last 10 s by the switch) and one of 3.0 at 15 s
        c = 100.0 if t < 5.0 else 4.0 if 8.0 <= t < 9.0 else 3.0 if 15.0 <= t < 16.0 else 2.0
        assert m.observe(c, learned=False) is None
    assert m.baseline == pytest.approx(3.0)  # the worst second of the last 10 s; the transient is left out
    for _ in range(100):
        assert m.observe(1.5, learned=True) is None  # better than the behaviour policy
    assert m.running == pytest.approx(1.5) and m.peak_ratio == pytest.approx(0.5)  # measured, not set to 1
    assert m.observe(float("nan"), learned=True) is not None
    reasons = [m.observe(50.0, learned=True) for _ in range(100)]
    assert any(r is not None and "limit 3x" in r for r in reasons)
    assert GainMonitor(0.01, MonitorConfig(factor=0.0)).observe(1e9, learned=True) is None  # switched off
    with pytest.raises(ValueError, match="window"):
        MonitorConfig(window=0.5, block=1.0)


def test_the_injected_fault_is_parsed_with_errors_that_say_what_is_wanted():
    assert parse_gain_fault("attitude:-1") == (1, -1.0, None) and parse_gain_fault("position:30") == (0, 30.0, None)
    assert parse_gain_fault("position.y:-1") == (0, -1.0, 1) and parse_gain_fault("attitude.yaw:2") == (1, 2.0, 2)
    for bad in ("yaw:-1", "attitude", "attitude:x", "attitude:nan", "position.roll:-1", "attitude.:1"):
        with pytest.raises(ValueError, match="GAME|SCALE"):
            parse_gain_fault(bad)


def test_validation_refuses_each_kind_of_bad_weights_with_its_reason():
    # the checks before a learned gain is flown, one at a time: exact GARE weights pass; each
    # corruption is refused for its own reason (the checks run in this order)
    from controller.games import position_game
    from controller.learning.bases import P_to_critic_weights, linear_basis, quadratic_basis
    from controller.learning.irl import Bases, pack_weights
    from controller.learning.learner import LearnerConfig, validate
    from controller.learning.policy_iteration import Iteration

    game = position_game(NominalModel.from_vehicle(load_vehicle()))
    bases = Bases(quadratic_basis(6), linear_basis(6), linear_basis(6))
    sol = solve_gare(game)
    cfg = LearnerConfig()

    def it(P=sol.P, K=sol.K, L=sol.L) -> Iteration:
        return Iteration(1, P_to_critic_weights(bases.critic, P), -K.T, L.T, 0.0, 0.0, 1)

    rng = np.random.default_rng(0)
    exact = it()
    Xi = rng.standard_normal((200, len(pack_weights(exact.Wc, exact.Wa, exact.Wd))))
    C = Xi @ pack_weights(exact.Wc, exact.Wa, exact.Wd)  # rows the exact weights satisfy

    def reason(i: Iteration, X=Xi, c=C) -> str:
        return validate(game, bases, i, X, c, cfg).reason

    assert reason(exact) == "ok"
    assert reason(it(K=sol.K * np.nan)) == "weights not finite"
    assert reason(it(P=-sol.P)) == "critic not positive definite"
    assert reason(it(K=-sol.K)) == "closed loop of the nominal model unstable"
    assert reason(exact, c=C + 0.5 * np.abs(C).mean() * rng.standard_normal(len(C))).startswith("Bellman residual")
    flat = Xi.copy()
    flat[:, 0] = 0.0  # one weight never seen by the data
    assert reason(exact, X=flat, c=flat @ pack_weights(exact.Wc, exact.Wa, exact.Wd)).startswith("excitation")
