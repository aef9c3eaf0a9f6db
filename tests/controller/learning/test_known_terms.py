"""Known signals with unknown coefficients (controller/learning/known_terms.py) in the model-free regression."""

import numpy as np
import pytest

from controller import frames
from controller.games import Costs
from controller.gare import relative_error, solve_gare
from controller.learning import known_terms
from controller.learning.learner import LearnerConfig, LearnerStatus, ModelFreeSettings
from controller.learning.model_free import AxesLayout, exact_theta
from controller.learning.model_free_learner import ModelFreeLearner
from tests.controller.learning.linear_data import feed_model_free, simulate_tracking
from tests.controller.learning.test_model_free import A22, KB, TRUE, B, _Bases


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


def test_the_euler_exact_signals_are_all_a_rigid_body_adds_to_the_linear_game():
    # oracle: the rigid body's Euler-angle acceleration by central differences of ϑ̇ = W(ϑ)ω along
    # J ω̇ = u - Dω - ω × Jω (controller.frames and np.cross, not known_terms). Less the linear game's
    # (u_i - d_i ϑ̇_i)/J_i it must be each axis' signals times coefficients that are constants of J and D
    rng = np.random.default_rng(7)
    J, D = rng.uniform(0.5, 2.0, 3), rng.uniform(0.1, 1.5, 3)
    ex, ey, ez = np.eye(3)

    def derivs(eul, om, u):
        return frames.euler_rates_from_body_rates(eul, om), (u - D * om - np.cross(om, J * om)) / J

    cols = known_terms.columns("euler-exact")
    Jx, Jy, Jz = J
    dx, dy, dz = D / J
    coef = ([1 / Jy, 1 / Jz, dx - dy, dx - dz, (Jy - Jz) / Jx, (Jz - Jx) / Jy, (Jx - Jy) / Jz, 1.0],
            [1 / Jy, 1 / Jz, dy - dz, (Jz - Jx) / Jy, (Jx - Jy) / Jz, 1.0],
            [1 / Jy, 1 / Jz, dz - dy, (Jz - Jx) / Jy, (Jx - Jy) / Jz, 1.0])
    for _ in range(20):
        eul, om, u = rng.uniform(-0.6, 0.6, 3), rng.uniform(-2, 2, 3), rng.uniform(-1, 1, 3)
        eps = 1e-5
        rate, omd = derivs(eul, om, u)
        acc = (derivs(eul + eps * rate, om + eps * omd, u)[0] - derivs(eul - eps * rate, om - eps * omd, u)[0]) / (2 * eps)
        s = known_terms.signals("euler-exact", eul[None], rate[None], u[None])[0]
        assert s.shape == (known_terms.count("euler-exact"),) == (20,)
        for a in range(3):
            left = acc[a] - (u[a] - D[a] * rate[a]) / J[a]
            right = float(np.dot(coef[a], s[list(cols[a])]))
            assert abs(left - right) < 1e-7 * max(1.0, abs(acc[a])), (a, left, right)
    assert [len(c) for c in cols] == [8, 6, 6] and sorted(sum(cols, ())) == list(range(20))


@pytest.mark.parametrize("terms, size, lam", [("euler-rigid", 3 * (9 + 16), (3, 16)),
                                              ("euler-exact", 3 * 9 + 2 * 20, (40,))])
def test_on_a_linear_plant_the_terms_cost_nothing_and_their_coefficients_vanish(terms, size, lam):
    # the plant has none of these terms: the learner with them must still find its game, and the exact
    # game (with zero coefficients) must satisfy the regression as well as without them
    data = simulate_tracking(A22, B, KB, T=100.0, seed=3)
    cfg = LearnerConfig(v_estimate="model-free")
    lr = ModelFreeLearner("attitude", Costs.paper(), KB, cfg, 0.01, terms=terms)
    feed_model_free(lr, data)
    assert isinstance(lr.layout, AxesLayout) and lr.layout.q == known_terms.count(terms) and lr.layout.size == size
    assert lr.status is LearnerStatus.LEARNED, lr.describe()
    sol = solve_gare(TRUE)
    assert relative_error(lr.history[-1].P(_Bases), sol.P) < 1e-4
    lam_ = lr.history[-1].extra["Lambda"]
    assert lam_.shape == lam and np.max(np.abs(lam_)) < 1e-3 * np.max(np.abs(sol.P))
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
    with pytest.raises(ValueError, match="none, euler-rigid, euler-exact"):
        known_terms.count("gyro")
