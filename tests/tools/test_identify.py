"""The linear model identified from a flight's learner inputs (evaluation only, for real autopilots
whose truth nobody has): on data from a known linear plant it returns that plant, with noise too,
and it says so when the data are too few. The oracle is the plant the test simulated."""

from __future__ import annotations

import numpy as np
import pytest

from controller.games import Costs, Game
from controller.learning.irl import GAUSS_NODES
from controller.tracking import behaviour_gain
from tests.controller.learning.linear_data import simulate_tracking
from tools.ground_truth import identify_from_learner_inputs

Z, I = np.zeros((3, 3)), np.eye(3)
A22 = -np.diag([0.27, 0.26, 0.1])
B = np.diag([1.03, 1.05, 0.8])
KB = behaviour_gain(Game("nominal", np.block([[Z, I], [Z, -0.2 * I]]), np.vstack([Z, I]), Costs.paper()))


def _identify(data, **kw):
    G = len(GAUSS_NODES)
    u_nodes = np.concatenate([np.zeros((1, G, 3)), np.repeat(data["u"][:-1, None], G, axis=1)])  # held over each tick
    return identify_from_learner_inputs(data["t"], data["yd"], u_nodes, **kw)


@pytest.mark.parametrize("pattern", [None, (8, 12)])
def test_a_known_linear_plant_is_identified(pattern):
    data = simulate_tracking(A22, B, KB, T=60.0, seed=1, pattern=pattern)
    ident = _identify(data)
    assert np.allclose(np.diag(ident.game.F[3:, 3:]), np.diag(A22), atol=1e-5)  # measured 2e-7
    assert np.allclose(np.diag(ident.game.G[3:]), np.diag(B), rtol=1e-5)
    assert ident.fit < 1e-6


def test_velocity_noise_leaves_the_gains_and_shows_in_the_residual():
    data = simulate_tracking(A22, B, KB, T=120.0, seed=2, noise=(0.0, 0.01))
    ident = _identify(data)
    assert np.allclose(np.diag(ident.game.G[3:]), np.diag(B), rtol=0.05)  # measured 1.1 %
    assert 0.05 < ident.fit < 0.9  # the noise is in the residual, not hidden


def test_too_few_data_are_refused_with_the_reason():
    data = simulate_tracking(A22, B, KB, T=10.5, seed=1)  # 0.5 s after the opening 10 s left out
    with pytest.raises(ValueError, match="fly longer"):
        _identify(data)


def test_the_opening_seconds_on_the_ground_are_left_out():
    # a real vehicle starts on the ground: thrust commanded, nothing moves, until it lifts off
    data = simulate_tracking(A22, B, KB, T=60.0, seed=1)
    data["yd"] = np.where((data["t"] < 4.0)[:, None], 0.0, data["yd"])
    assert np.allclose(np.diag(_identify(data).game.G[3:]), np.diag(B), rtol=1e-5)
    grounded = _identify(data, after=0.0)
    assert not np.allclose(np.diag(grounded.game.G[3:]), np.diag(B), rtol=0.05) and grounded.fit > 0.1
