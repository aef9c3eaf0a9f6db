"""The learner against the exact GARE solution of SPEC §5 (never against itself)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from controller.games import Costs, NominalModel, attitude_game, position_game
from controller.gare import GareError, closed_loop, gare_residual, policy_value, relative_error, solve_gare
from controller.learning.bases import P_to_critic_weights, PolynomialBasis, critic_weights_to_P, linear_basis, quadratic_basis
from controller.learning.irl import Bases, bellman_rows, pack_weights, trajectory_moments, unpack_weights, window_moments
from controller.learning.policy_iteration import exact_weights, policy_iteration, relative_residual
from controller.learning.solvers import R3F2, BatchLS, NormalizedGD, make_solver, r3f2_batch
from tests.controller.learning.linear_data import simulate

B = Bases(quadratic_basis(6), linear_basis(6), linear_basis(6))
GAMES = {"position": position_game(NominalModel()), "attitude": attitude_game(NominalModel())}
I3 = np.eye(3)


def test_gare_matches_the_numbers_in_spec():
    pos = solve_gare(GAMES["position"])
    assert pos.P == pytest.approx(np.block([[2.25967 * I3, 1.52753 * I3], [1.52753 * I3, 2.86807 * I3]]), abs=1e-5)
    assert pos.K == pytest.approx(np.hstack([1.09109 * I3, 2.04862 * I3]), abs=1e-5)
    att = solve_gare(GAMES["attitude"])
    assert np.diag(att.P[:3, :3]) == pytest.approx([1.42376, 1.42376, 1.61668], abs=1e-5)
    assert np.diag(att.P[:3, 3:]) == pytest.approx([0.24440, 0.24440, 0.48881], abs=1e-5)
    assert np.diag(att.P[3:, 3:]) == pytest.approx([0.28531, 0.28531, 0.64921], abs=1e-5)
    assert att.K == pytest.approx(np.hstack([1.09109 * I3, np.diag([1.27371, 1.27371, 1.44912])]), abs=1e-5)
    for sol, game in ((pos, GAMES["position"]), (att, GAMES["attitude"])):
        assert sol.residual < 1e-9 and np.max(np.abs(gare_residual(game, sol.P))) < 1e-9
        assert np.all(np.linalg.eigvals(closed_loop(game, sol.K, sol.L)).real < 0)
        assert sol.L == pytest.approx(game.G.T @ sol.P / 5.0)


def test_gare_without_a_saddle_point_says_so():
    weak = position_game(NominalModel(), Costs(1.2 * np.eye(6), 1.4 * np.eye(3), 0.05))
    with pytest.raises(GareError, match="η²"):
        solve_gare(weak)


@pytest.mark.parametrize("name", ["position", "attitude"])
def test_a_policys_value_is_its_cost_against_its_own_worst_disturbance(name):
    # oracle: for the worst disturbance v = η⁻²GᵀP_K ξ the closed loop's cost solves a Lyapunov equation
    # (scipy's, not the Riccati solver); at K* the value is the GARE's P, any other K costs more
    game = GAMES[name]
    c, sol = game.costs, solve_gare(GAMES[name])
    assert np.allclose(policy_value(game, sol.K), sol.P, rtol=1e-9, atol=1e-9)
    for scale in (0.7, 1.5):
        K = scale * sol.K
        P = policy_value(game, K)
        L = game.G.T @ P / c.eta2
        A = game.F - game.G @ K + game.G @ L
        lyap = sla.solve_continuous_lyapunov(A.T, -(c.Q + K.T @ c.R @ K - c.eta2 * L.T @ L))
        assert np.allclose(P, lyap, rtol=1e-8, atol=1e-10)
        assert np.trace(P) > np.trace(sol.P)
    assert policy_value(game, -sol.K) is None  # the closed loop unstable: no finite worst-case cost


def test_bases_have_the_papers_sizes_and_the_critic_is_xi_P_xi():
    assert B.critic.size == 21 and B.actor.size == 6 and B.n_weights(3) == 57
    rng = np.random.default_rng(1)
    P = rng.normal(size=(6, 6))
    P = P + P.T
    w = P_to_critic_weights(B.critic, P)
    assert critic_weights_to_P(B.critic, w) == pytest.approx(P)
    x = rng.normal(size=6)
    assert w @ B.critic(x) == pytest.approx(x @ P @ x)
    cubic = PolynomialBasis(3, (1, 2, 3))
    assert cubic.size == 3 + 6 + 10
    x3 = rng.normal(size=3)
    h = 1e-6
    num = np.column_stack([(cubic(x3 + h * e) - cubic(x3 - h * e)) / (2 * h) for e in np.eye(3)])
    assert cubic.jacobian(x3) == pytest.approx(num, abs=1e-6)


def test_weight_packing_round_trips():
    rng = np.random.default_rng(2)
    Wc, Wa, Wd = rng.normal(size=21), rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    w = pack_weights(Wc, Wa, Wd)
    assert w[21 + 6 * 2 + 4] == Wa[4, 2]  # column-stacked vec
    for a, b in zip(unpack_weights(w, B, 3), (Wc, Wa, Wd)):
        assert np.array_equal(a, b)


@pytest.fixture(scope="module")
def data():
    out = {}
    for name, game in GAMES.items():
        sol = solve_gare(game)
        Kb = (2.0 if name == "position" else 1.5) * sol.K  # stabilising, not optimal
        out[name] = (game, sol, Kb, simulate(game, Kb, seed=3))
    return out


def test_moments_give_the_rows_of_the_definition(data):
    """Rows built from moments equal Ξ, C integrated straight from SPEC §6's definition."""
    game, sol, Kb, (t, x, u, v) = data["attitude"]
    mom = trajectory_moments(t[:101], x[:101], u[:101], v[:101], 10, game, B)
    rng = np.random.default_rng(4)
    Wa, Wd = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    Xi, C = bellman_rows(mom, Wa, Wd, game)
    R, Q, eta2 = game.costs.R, game.costs.Q, game.costs.eta2
    for k in range(len(mom)):
        s = slice(10 * k, 10 * k + 11)
        ts, xs, us, vs = t[s], x[s], u[s], v[s]
        ut, vt = us - xs @ Wa, vs - xs @ Wd
        wts = np.full(len(ts), ts[1] - ts[0])
        wts[[0, -1]] *= 0.5
        row_a = np.concatenate([2 * np.sum(wts[:, None] * (ut @ R)[:, [kk]] * xs, axis=0) for kk in range(3)])
        row_d = np.concatenate([-2 * eta2 * np.sum(wts[:, None] * vt[:, [kk]] * xs, axis=0) for kk in range(3)])
        uh, vh = xs @ Wa, xs @ Wd
        c = -np.sum(wts * (np.einsum("ki,ij,kj->k", xs, Q, xs) + np.einsum("ki,ij,kj->k", uh, R, uh) - eta2 * np.sum(vh * vh, 1)))
        assert Xi[k, 21:39] == pytest.approx(row_a, rel=1e-10, abs=1e-12)
        assert Xi[k, 39:] == pytest.approx(row_d, rel=1e-10, abs=1e-12)
        assert Xi[k, :21] == pytest.approx(B.critic(xs[-1]) - B.critic(xs[0]))
        assert C[k] == pytest.approx(c, rel=1e-10)
        single = window_moments(ts, xs, us, vs, game, B)
        assert single.Maa[0] == pytest.approx(mom.Maa[k]) and single.q_int[0] == pytest.approx(mom.q_int[k])


@pytest.mark.parametrize("name", ["position", "attitude"])
def test_exact_solution_fits_the_rows(data, name):
    game, sol, Kb, (t, x, u, v) = data[name]
    mom = trajectory_moments(t, x, u, v, 10, game, B)
    Xi, C = bellman_rows(mom, -sol.K.T, sol.L.T, game)
    assert relative_residual(Xi, C, exact_weights(sol.P, sol.K, sol.L, B)) < 5e-3  # trapezoid at 100 Hz


@pytest.mark.parametrize("name", ["position", "attitude"])
@pytest.mark.parametrize("solver", ["r3f2", "ls"])
def test_policy_iteration_reaches_the_gare_solution(data, name, solver):
    game, sol, Kb, (t, x, u, v) = data[name]
    mom = trajectory_moments(t, x, u, v, 10, game, B)
    factory = (lambda: R3F2(rho=1.0, p0=1e6)) if solver == "r3f2" else BatchLS
    res = policy_iteration(mom, game, B, factory, Kb, max_iterations=10)
    it = res.final
    assert res.converged and len(res.history) <= 6
    assert relative_error(it.P(B), sol.P) < 0.01
    assert relative_error(it.K, sol.K) < 0.01
    assert relative_error(it.L, sol.L) < 0.02
    assert relative_error(res.history[0].K, sol.K) > relative_error(it.K, sol.K)


def test_without_exploration_the_regression_is_rank_deficient():
    game = GAMES["position"]
    sol = solve_gare(game)
    Kb = 2.0 * sol.K
    t, x, u, v = simulate(game, Kb, T=30.0, explore=0.0, seed=5)
    mom = trajectory_moments(t, x, u, v, 10, game, B)
    Xi, _ = bellman_rows(mom, -Kb.T, np.zeros((6, 3)), game)
    s = np.linalg.svd(Xi, compute_uv=False)
    assert np.sum(s > s[0] * 1e-9) < 57  # ũ = u - û is identically zero at j = 0
    t, x, u, v = simulate(game, Kb, T=30.0, explore=1.0, seed=5)
    mom = trajectory_moments(t, x, u, v, 10, game, B)
    Xi, _ = bellman_rows(mom, -Kb.T, np.zeros((6, 3)), game)
    s = np.linalg.svd(Xi, compute_uv=False)
    assert np.sum(s > s[0] * 1e-9) == 57


def test_r3f2_recursion_equals_its_batch_closed_form():
    rng = np.random.default_rng(6)
    Xi, C = rng.normal(size=(300, 12)), rng.normal(size=300)
    w0 = rng.normal(size=12)
    for rho, p0 in ((1.0, 10.0), (0.98, 0.5)):
        s = R3F2(rho=rho, p0=p0)
        s.reset(12, w0)
        s.fit(Xi, C)
        assert s.weights == pytest.approx(r3f2_batch(Xi, C, w0, p0, rho), rel=1e-6, abs=1e-8)
        assert s.excitation() > 0


@pytest.mark.parametrize("name", ["position", "attitude"])
def test_each_solver_against_a_batch_solve_on_the_same_rows(data, name):
    game, sol, Kb, (t, x, u, v) = data[name]
    mom = trajectory_moments(t, x, u, v, 10, game, B)
    Xi, C = bellman_rows(mom, -Kb.T, np.zeros((6, 3)), game)
    # the least-squares answer from the normal equations (Cholesky; BatchLS itself uses lstsq), well
    # posed here: Ξ has full column rank with a condition number of a few hundred
    lsq = sla.cho_solve(sla.cho_factor(Xi.T @ Xi), Xi.T @ C)
    r = R3F2(rho=1.0, p0=1e8)
    r.reset(57)
    r.fit(Xi, C)
    assert r.weights == pytest.approx(lsq, rel=1e-3, abs=1e-4)
    ls = BatchLS()
    ls.reset(57)
    ls.fit(Xi, C)
    assert ls.weights == pytest.approx(lsq)
    # and on noise-free targets built from known weights, both give those weights back
    theta = np.random.default_rng(8).normal(size=57)
    for s, tol in ((BatchLS(), 1e-9), (R3F2(rho=1.0, p0=1e8), 1e-3)):  # R3F2: its prior P₀ = 1e8 I pulls a little
        s.reset(57)
        for row, c in zip(Xi[:560], Xi[:560] @ theta):  # row by row ...
            s.update(row, c)
        s.fit(Xi[560:], Xi[560:] @ theta)  # ... and as a block (40 rows: too few on their own)
        assert s.weights == pytest.approx(theta, rel=tol, abs=tol), s.name
    # gradient descent moves towards the least-squares answer, but slowly (the paper's point)
    errs = []
    for epochs in (1, 10, 100):
        gd = NormalizedGD(alpha=0.5, epochs=epochs)
        gd.reset(57)
        gd.fit(Xi, C)
        errs.append(np.linalg.norm(gd.weights - lsq))
    assert errs[2] < errs[1] < errs[0] < np.linalg.norm(lsq)
    assert errs[2] > 1e-3 * np.linalg.norm(lsq)  # still not there after 100 passes


def test_make_solver_names_the_choices():
    assert make_solver("r3f2").name == "r3f2" and make_solver("gd").name == "gd"
    with pytest.raises(ValueError, match="r3f2, ls, gd"):
        make_solver("adam")
    with pytest.raises(ValueError, match="rho"):
        R3F2(rho=1.5)


def test_compiled_tick_by_tick_windows_equal_the_numpy_window_quadrature():
    """OnlineLearner.ingest_tick (compiled, per interval) == irl.subtick_moments (numpy, per window)."""
    from controller.learning.irl import GAUSS_NODES, subtick_moments
    from controller.learning.learner import LearnerConfig, OnlineLearner

    game = GAMES["attitude"]
    rng = np.random.default_rng(9)
    M, h = 10, 0.01
    t = np.arange(3 * M + 1) * h
    y = np.cumsum(rng.normal(scale=0.01, size=(len(t), 3)), axis=0)
    y[:, 2] += 3.1  # the yaw crosses ±π: the error is wrapped
    y[:, 2] = (y[:, 2] + np.pi) % (2 * np.pi) - np.pi
    yd = rng.normal(size=(len(t), 3))
    u = rng.normal(size=(len(t), 3))
    ref = rng.normal(scale=0.1, size=(len(t), 2, 3))
    ref_nodes = rng.normal(scale=0.1, size=(len(t), len(GAUSS_NODES), 3, 3))
    ref[:, 0, 2] += y[:, 2]  # the heading reference follows the plant across ±π: small, wrapped errors
    ref_nodes[:, :, 0, 2] += y[:, None, 2]
    lr = OnlineLearner(game, B, np.zeros((3, 6)), LearnerConfig(window_ticks=M))
    for k in range(len(t)):
        lr.ingest_tick(t[k], y[k], yd[k], u[k], ref[k], ref_nodes[k], wrap=(2,))
    assert lr.windows == 3
    for w in range(3):
        s = slice(w * M, w * M + M + 1)
        ref_mom = subtick_moments(t[s], y[s], yd[s], u[s][:-1], ref[s], ref_nodes[s][:-1], game, B, wrap=(2,))
        got = lr._parts[w]
        for f in ("dphi_c", "q_int", "Maa", "Mua", "Mdd", "Mvd", "t0", "t1"):
            assert getattr(got, f) == pytest.approx(getattr(ref_mom, f), rel=1e-9, abs=1e-12), f


def test_a_window_whose_wrapped_angle_error_nears_pi_is_dropped():
    """An angle error beyond 3 rad (near ±π, where V is not periodic) at any tick of a window drops that
    window, counted; the windows before and after it are kept."""
    from controller.learning.irl import GAUSS_NODES
    from controller.learning.learner import LearnerConfig, OnlineLearner

    game = GAMES["attitude"]
    M, h = 10, 0.01
    lr = OnlineLearner(game, B, np.zeros((3, 6)), LearnerConfig(window_ticks=M))
    zeros = np.zeros(3)
    for k in range(3 * M + 1):
        y = np.array([0.0, 0.0, 3.05 if k == M + 4 else 0.1])  # one tick of the second window near π
        lr.ingest_tick(k * h, y, zeros, zeros, np.zeros((2, 3)), np.zeros((len(GAUSS_NODES), 3, 3)), wrap=(2,))
    assert (lr.windows, lr.dropped_windows) == (2, 1)
    assert [p.t0[0] for p in lr._parts] == pytest.approx([0.0, 2 * M * h])


def test_sub_tick_quadrature_matches_the_exact_integrals_of_a_known_flight():
    """From 100-Hz samples and held inputs only, the window integrals ∫ξξᵀ, ∫uξᵀ, ∫vξᵀ, ∫ξᵀQξ match
    those of the true continuous trajectory (integrated at 10 kHz with the true v) to ~1e-5."""
    from controller.learning.learner import LearnerConfig, OnlineLearner

    game = GAMES["attitude"]
    h, sub = 0.01, 100
    rng = np.random.default_rng(11)
    fv, pv = rng.uniform(0.5, 6.0, (3, 3)), rng.uniform(0, 2 * np.pi, (3, 3))

    def v_of(t):
        return 0.4 * np.sin(fv * t + pv).sum(1)

    Kb = 1.5 * solve_gare(game).K
    x = np.array([0.3, -0.2, 0.1, 0.0, 0.5, -0.4])
    lr = OnlineLearner(game, B, Kb, LearnerConfig(window_ticks=10))
    Q = game.costs.Q
    exact = {"Maa": np.zeros((6, 6)), "Mua": np.zeros((3, 6)), "Mvd": np.zeros((3, 6)), "q": 0.0}
    dtau = h / sub
    nodes = np.zeros((3, 3, 3))
    for k in range(11):
        t = k * h
        u = -Kb @ x + 0.3 * np.sin(np.array([3.0, 5.0, 7.0]) * t)
        lr.ingest_tick(t, x[:3], x[3:], u, np.zeros((2, 3)), nodes)
        if k == 10:
            break
        for j in range(sub):  # the truth: RK4 at 10 kHz, trapezoid on the fine grid
            tau = t + j * dtau

            def f(tt, xx):
                return game.F @ xx + game.G @ (u + v_of(tt))

            k1 = f(tau, x)
            k2 = f(tau + dtau / 2, x + dtau / 2 * k1)
            k3 = f(tau + dtau / 2, x + dtau / 2 * k2)
            k4 = f(tau + dtau, x + dtau * k3)
            x_new = x + dtau / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            for a, b, w in ((x, tau, 0.5 * dtau), (x_new, tau + dtau, 0.5 * dtau)):
                exact["Maa"] += w * np.outer(a, a)
                exact["Mua"] += w * np.outer(u, a)
                exact["Mvd"] += w * np.outer(v_of(b), a)
                exact["q"] += w * a @ Q @ a
            x = x_new
    got = lr._parts[0]
    for key, mine in (("Maa", got.Maa[0]), ("Mua", got.Mua[0]), ("Mvd", got.Mvd[0]), ("q", got.q_int[0])):
        scale = np.max(np.abs(exact[key]))
        assert np.max(np.abs(mine - exact[key])) < 1e-4 * scale, key
