"""Learner faults never reach the actuators: samples that are not finite are refused, a huge
disturbance leaves either the exact GARE gain or the behaviour gain in use, and a learned gain that
misbehaves on the plant is given up for the behaviour gain while the flight goes on."""

from __future__ import annotations

import numpy as np
import pytest

from controller.gain_monitor import GainMonitor, MonitorConfig
from controller.games import NominalModel
from controller.gare import relative_error, solve_gare
from controller.learner import LearnerStatus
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

    def __init__(self, ctrl: GameTheoreticController, game: int, scale: float) -> None:
        super().__init__(ctrl, game, scale)
        self.t_reverted = None
        self.events: list[tuple[float, str]] = []
        self.max_tilt_after = 0.0

    def tick(self, tel):  # noqa: ANN001, ANN201
        out = super().tick(tel)
        self.events += [(tel.t, e) for e in self.ctrl.events]
        if self.t_injected is not None:
            self.max_tilt_after = max(self.max_tilt_after, float(np.max(np.abs(tel.euler[:2]))))
            if self.t_reverted is None and self.ctrl.learners[self.game].status is LearnerStatus.REVERTED:
                self.t_reverted = tel.t
        return out


@pytest.mark.parametrize("game,scale", [(1, -1.0), (1, 30.0), (0, -1.0)],
                         ids=["attitude-sign-flipped", "attitude-30x", "position-sign-flipped"])
def test_a_learned_gain_that_misbehaves_in_flight_is_replaced_by_the_behaviour_gain(game, scale):
    ctrl = _controller()
    tamper = _Tamper(ctrl, game, scale)
    log = fly(tamper, duration=45.0)
    lr = ctrl.learners[game]
    assert tamper.t_injected is not None and 20.0 < tamper.t_injected < 30.0
    assert lr.status is LearnerStatus.REVERTED and lr.gain is None
    assert tamper.t_reverted - tamper.t_injected < 2.0
    assert np.array_equal(ctrl.K[game], ctrl.K_behaviour[game])
    assert "running cost" in lr.describe() and "behaviour policy restored" in lr.describe()
    assert any("restored" in e for _, e in tamper.events)  # said once, at the tick it happened
    # the flight goes on: back on the figure eight under the behaviour gain, between the paper's
    # disturbance windows (18.75-25 s and from 37.5 s on; the behaviour policy alone is within 4 cm there)
    late = (log.t > 33.0) & (log.t < 37.5)
    assert np.sqrt(np.mean(np.sum(log.xi1[late, :3] ** 2, axis=1))) < 0.25
    assert tamper.max_tilt_after < 1.2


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


def test_the_monitor_counts_only_the_behaviour_policy_in_its_baseline_and_reverts_on_nan():
    m = GainMonitor(0.01, MonitorConfig(factor=3.0, tau=0.1))
    for _ in range(100):
        assert m.observe(2.0, learned=False) is None
    assert m.baseline == 2.0
    for _ in range(100):
        assert m.observe(1.0, learned=True) is None  # better than the behaviour policy
    assert m.peak_ratio == 1.0
    assert m.observe(float("nan"), learned=True) is not None
    reasons = [m.observe(50.0, learned=True) for _ in range(100)]
    assert any(r is not None and "limit 3x" in r for r in reasons)
    assert GainMonitor(0.01, MonitorConfig(factor=0.0)).observe(1e9, learned=True) is None  # switched off


def test_the_injected_fault_is_parsed_with_errors_that_say_what_is_wanted():
    assert parse_gain_fault("attitude:-1") == (1, -1.0) and parse_gain_fault("position:30") == (0, 30.0)
    for bad in ("yaw:-1", "attitude", "attitude:x", "attitude:nan"):
        with pytest.raises(ValueError, match="GAME:SCALE|SCALE"):
            parse_gain_fault(bad)
