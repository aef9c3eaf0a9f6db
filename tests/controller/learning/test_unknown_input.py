"""An unknown input that comes, varies and goes (controller/learning/unknown_input.py), and the model-free learner
learning through it instead of waiting it out.

Oracles: regression rows the test builds itself from a known θ and a known per-block input, and the GARE
of the linear plant that produced a flight's data (scipy's Riccati solver on its F, G).
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.games import Costs
from controller.gare import relative_error, solve_gare
from controller.learning import unknown_input as ui
from controller.learning.calm_gate import CalmGate
from controller.learning.learner import LearnerConfig, LearnerStatus, ModelFreeSettings
from controller.learning.model_free import AxesLayout
from controller.learning.model_free_learner import ModelFreeLearner
from tests.controller.learning.linear_data import feed_model_free, simulate_tracking
from tests.controller.learning.test_model_free import A22, KB, TRUE, B, _Bases


def _rows(rng, n_blocks=30, per_block=20, jump_block=None, own_blocks=()):
    """Rows of one axis' group: Ξ θ plus -2 Sx·b per block (b the flight's constant, or a block's own),
    and, in ``jump_block``, a b that changes halfway through the block."""
    lay = AxesLayout(1)
    theta = rng.normal(size=lay.size)
    n = n_blocks * per_block
    Xi = rng.normal(size=(n, lay.size))
    blocks = np.repeat(np.arange(n_blocks), per_block)
    C = Xi @ theta
    b_cols = [7, 8]
    for k in range(n_blocks):
        r = blocks == k
        if k in own_blocks:
            b = rng.normal(size=2) * 3.0
            C[r] += Xi[r][:, b_cols] @ (b - theta[b_cols])
        if k == jump_block:
            half = np.flatnonzero(r)[per_block // 2:]
            C[half] += Xi[half][:, b_cols] @ np.array([40.0, -25.0])
    return lay, theta, Xi, C, blocks


def _fit(Xi, C):
    return np.linalg.lstsq(Xi, C, rcond=None)[0]


def test_a_blocks_own_input_is_eliminated_exactly():
    rng = np.random.default_rng(0)
    lay, theta, Xi, C, blocks = _rows(rng, own_blocks=(3, 4, 17))
    groups = ui.groups_of(lay, len(C))
    core = list(range(7))
    # one b for the flight cannot hold those blocks
    assert np.max(np.abs(_fit(Xi, C)[core] - theta[core])) > 1e-2
    X2, C2 = ui.within_blocks(Xi, C, blocks, groups)
    assert np.all(X2[:, [7, 8]] == 0.0)
    assert np.max(np.abs(_fit(X2, C2)[core] - theta[core])) < 1e-10
    # only the blocks that need it: the others keep their rows as they are
    only = np.isin(blocks, (3, 4, 17))
    X3, C3 = ui.within_blocks(Xi, C, blocks, groups, only=only)
    assert np.array_equal(X3[~only], Xi[~only]) and np.array_equal(C3[~only], C[~only])
    assert np.max(np.abs(_fit(X3, C3)[core] - theta[core])) < 1e-10


def test_blocks_are_judged_shared_own_input_or_left_out():
    rng = np.random.default_rng(1)
    lay, theta, Xi, C, blocks = _rows(rng, own_blocks=(5, 6), jump_block=20)
    code = ui.classify(Xi, C, blocks, ui.groups_of(lay, len(C)), z=5.0)
    per = code.reshape(30, 20)
    assert np.all(per == per[:, :1])  # a block is one thing
    kinds = per[:, 0]
    assert kinds[20] == ui.LEFT_OUT
    assert list(np.flatnonzero(kinds == ui.OWN)) == [5, 6]
    assert np.count_nonzero(kinds == ui.SHARED) == 27
    Xo, Co, _ = ui.eliminate(Xi, C, None, _Windows(blocks), lay, 1.0, False, code)
    assert np.max(np.abs(_fit(Xo, Co)[:7] - theta[:7])) < 1e-10


class _Windows:
    """What :func:`unknown_input.eliminate` reads of the windows: their times (one window a row here)."""

    def __init__(self, blocks):
        self.t0 = blocks.astype(float) + 0.25
        self.t1 = self.t0 + 0.5
        self.Sxt = None

    def __len__(self):
        return len(self.t0)


def test_a_plain_fit_would_be_carried_by_one_jump():
    # why the judging fit is robust: one block in thirty with a jump moves the plain fit's weights by far
    # more than the 1e-10 the trimmed fit leaves
    rng = np.random.default_rng(2)
    lay, theta, Xi, C, blocks = _rows(rng, jump_block=11)
    assert np.max(np.abs(_fit(Xi, C)[:7] - theta[:7])) > 0.05
    code = ui.classify(Xi, C, blocks, ui.groups_of(lay, len(C)), z=5.0)
    assert set(np.unique(code.reshape(30, 20)[:, 0])) == {ui.SHARED, ui.LEFT_OUT}


def _disturbance(t):
    """A disturbance that switches on at 7.3 s and off at 15.1 s, varying slowly meanwhile (per axis): inside
    the learner's first 20 s of windows."""
    on = 7.3 <= t < 15.1
    return np.array([0.4 + 0.1 * np.sin(0.1 * t), -0.3, 0.5 * np.cos(0.1 * t)]) if on else np.zeros(3)


@pytest.fixture(scope="module")
def disturbed():
    return simulate_tracking(A22, B, KB, T=80.0, seed=5, d=_disturbance)


def _learner(data, **settings):
    cfg = LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(**settings))
    gate = CalmGate(1, 2.0, 3.0, 6.0, 10) if settings.get("disturbance") == "gate" else None
    lr = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01, gate=gate)
    feed_model_free(lr, data)
    return lr


def test_the_learner_learns_through_a_disturbance_that_comes_and_goes(disturbed):
    sol = solve_gare(TRUE)
    lr = _learner(disturbed)
    assert lr.status is LearnerStatus.LEARNED, lr.describe()
    assert relative_error(lr.history[-1].P(_Bases), sol.P) < 1e-4
    assert lr.outlier_rows > 0  # the blocks it switched in were left out
    assert lr.own_input_rows > 0  # the blocks it acted over were kept, with an input of their own
    # the same data with the flight's one constant input only: the disturbance biases the game
    one = _learner(disturbed, outlier_z=float("inf"), max_uncertainty=1.0, max_retries=0)
    assert one.history and relative_error(one.history[-1].P(_Bases), sol.P) > 1e-2


def test_settings_are_checked_when_made():
    for bad in ({"disturbance": "wait"}, {"input_block_s": 0.0}, {"outlier_z": -1.0}, {"calm_min_blocks": 1}):
        with pytest.raises(ValueError):
            ModelFreeSettings(**bad)
