"""The controller's period in two halves (``command`` then ``learn``), as the companion calls it so the
setpoints leave before the learners work: misuse is refused, and the commands are those of ``tick``."""

from __future__ import annotations

import numpy as np
import pytest

from controller.games import NominalModel
from controller.reference import FigureEight
from controller.tracking import ControllerConfig, GameTheoreticController, Telemetry
from sitl_sim.vehicle import load_vehicle


def _controller() -> GameTheoreticController:
    v = load_vehicle()
    cfg = ControllerConfig(thrust_max=v.thrust_max, torque_max=tuple(v.torque_max))
    return GameTheoreticController(NominalModel.from_vehicle(v), FigureEight(), cfg)


def _tel(k: int) -> Telemetry:
    t = 0.01 * k
    return Telemetry(t, np.array([0.1 * np.sin(t), 0.05, 0.02 * t]), np.array([0.01, -0.02, 0.0]),
                     np.array([0.01, -0.02, 0.1 * t]), np.array([0.0, 0.01, 0.02]))


def test_learn_must_follow_each_command():
    ctrl = _controller()
    with pytest.raises(RuntimeError, match="command"):
        ctrl.learn()
    ctrl.command(_tel(0))
    with pytest.raises(RuntimeError, match="learn"):
        ctrl.command(_tel(1))
    ctrl.learn()
    ctrl.command(_tel(1))


def test_the_halves_give_ticks_commands_and_ticks_learning():
    whole, halves = _controller(), _controller()
    for k in range(300):
        a = whole.tick(_tel(k))
        b = halves.command(_tel(k))
        for name in ("thrust", "attitude_ref", "torque", "xi1", "xi2", "u1", "u2"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
        c = halves.learn()
        assert c.learned == a.learned and np.array_equal(c.torque, a.torque)
    assert [lr.windows for lr in whole.learners] == [lr.windows for lr in halves.learners]
    assert all(lr.windows > 0 for lr in whole.learners)  # the learners did take data


class _Counting:
    """A trajectory that counts its samples."""

    def __init__(self, inner) -> None:  # noqa: ANN001
        self.inner, self.calls = inner, 0

    def sample(self, t: float):  # noqa: ANN201
        self.calls += 1
        return self.inner.sample(t)


def test_a_period_prepared_ahead_commands_as_one_that_was_not():
    plain, ahead = _controller(), _controller()
    ahead.trajectory = _Counting(ahead.trajectory)
    for k in range(300):
        a = plain.command(_tel(k))
        before = ahead.trajectory.calls
        b = ahead.command(_tel(k))
        taken = ahead.trajectory.calls == before  # the reference came from prepare()
        assert taken == (k > 0 and k % 7 != 3), k  # (every 7th period was prepared for the wrong time)
        for name in ("thrust", "attitude_ref", "torque", "xi1", "xi2", "u1", "u2"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
        plain.learn()
        ahead.learn()
        ahead.prepare(0.01 * (k + 1) + (0.005 if k % 7 == 2 else 0.0))
        assert all(e._ahead is not None for e in ahead.exploration) and ahead.filter._ahead is not None
    assert [lr.windows for lr in plain.learners] == [lr.windows for lr in ahead.learners] != [0, 0]
