"""Known signals with unknown coefficients (controller/known_terms.py) in the model-free regression."""

import numpy as np
import pytest

from controller import known_terms
from controller.games import Costs
from controller.gare import relative_error, solve_gare
from controller.learner import LearnerConfig, LearnerStatus, ModelFreeSettings
from controller.model_free import AxesLayout, exact_theta
from controller.model_free_learner import ModelFreeLearner
from tests.controller.linear_data import feed_model_free, simulate_tracking
from tests.controller.test_model_free import A22, B, KB, TRUE, _Bases


def test_the_euler_rigid_signals_are_the_products_they_name():
    rng = np.random.default_rng(0)
    a, r, u = rng.normal(size=(3, 5, 3))
    s = known_terms.signals("euler-rigid", a, r, u)
    phi, th, dphi, dth, dpsi = a[:, 0], a[:, 1], r[:, 0], r[:, 1], r[:, 2]
    want = [th * u[:, 2], phi * u[:, 2], phi * dpsi * dpsi, th * dpsi * dpsi, dphi * dth, phi * u[:, 1],
            phi * dphi * dpsi, th * dth * dpsi]
    assert s.shape == (5, known_terms.count("euler-rigid")) == (5, 8)
    np.testing.assert_allclose(s, np.stack(want, axis=1), rtol=1e-15, atol=0)
    assert known_terms.signals("none", a, r, u).shape == (5, 0)


def test_on_a_linear_plant_the_terms_cost_nothing_and_their_coefficients_vanish():
    # the plant has none of these products: the learner with them must still find its game, and the exact
    # game (with zero coefficients) must satisfy the regression as well as without them
    data = simulate_tracking(A22, B, KB, T=100.0, seed=3)
    cfg = LearnerConfig(v_estimate="model-free")
    lr = ModelFreeLearner("attitude", Costs.paper(), KB, cfg, 0.01, terms="euler-rigid")
    feed_model_free(lr, data)
    assert isinstance(lr.layout, AxesLayout) and lr.layout.q == 8 and lr.layout.size == 3 * (9 + 16)
    assert lr.status is LearnerStatus.LEARNED, lr.describe()
    sol = solve_gare(TRUE)
    assert relative_error(lr.history[-1].P(_Bases), sol.P) < 1e-4
    lam = lr.history[-1].extra["Lambda"]
    assert lam.shape == (3, 16) and np.max(np.abs(lam)) < 1e-3 * np.max(np.abs(sol.P))
    theta = exact_theta(sol.P, TRUE.G, TRUE.F, lr.layout)
    assert lr.residual_at_theta(theta, sol.K, sol.L) < 1e-5


@pytest.mark.parametrize("settings, match", [
    ({"estimator": "iv"}, "no instruments for known terms"),
    ({"structure": "full"}, "structure = 'axes'"),
])
def test_terms_with_what_cannot_hold_them_are_refused(settings, match):
    cfg = LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(**settings))
    with pytest.raises(ValueError, match=match):
        ModelFreeLearner("attitude", Costs.paper(), KB, cfg, 0.01, terms="euler-rigid",
                         probe_freqs=np.ones(3))


def test_an_unknown_name_says_the_choices():
    with pytest.raises(ValueError, match="none, euler-rigid"):
        known_terms.count("gyro")
