"""The actuator lag found from data (controller/learning/input_lag.py), against systems whose lag we set."""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from controller.learning.input_lag import InputLag, LagSettings, interval_integral


def _fly(tau: float, seconds: float = 30.0, dt: float = 0.01, noise: float = 0.0, seed: int = 0):
    """A damped double integrator per axis (ÿ = -0.3 ẏ + 0.8 s + 0.1) whose input s is the command u
    through a first-order lag τ (u: feedback plus random steps, held each tick); exact discretisation
    by scipy (the oracle, independent of the module's own filter formula). Returns (t, ẏ, u)."""
    rng = np.random.default_rng(seed)
    A = np.array([[-0.3, 0.8], [0.0, -1.0 / tau]]) if tau > 0 else np.array([[-0.3]])
    B = np.array([[0.0], [1.0 / tau]]) if tau > 0 else np.array([[0.8]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(len(A)), 0), dt)
    n = int(round(seconds / dt))
    x = np.zeros((3, len(A)))
    yd, u = np.zeros((n + 1, 3)), np.zeros((n, 3))
    c = 0.1 * np.linalg.solve(A, np.eye(len(A))[:, :1])[:, 0] if tau > 0 else None
    for k in range(n):
        u[k] = -1.5 * x[:, 0] + rng.normal(0, 1.0, 3)
        # the constant input 0.1 enters the rate equation: shift by its particular solution
        for i in range(3):
            if tau > 0:
                x[i] = Ad @ (x[i] + c) + Bd[:, 0] * u[k, i] - c
            else:
                x[i] = Ad @ x[i] + Bd[:, 0] * u[k, i] + 0.1 * (Ad[0, 0] - 1) / -0.3
        yd[k + 1] = x[:, 0] + noise * rng.normal(0, 1.0, 3)
    return dt * np.arange(n + 1), yd, u


def _estimate(t, yd, u, settings=None):
    lag = InputLag(3, 3, settings or LagSettings(start=1.0, end=25.0))
    decided_at = None
    for k in range(len(u)):
        h = t[k + 1] - t[k]
        every = lag.nodes(h, u[k])
        if lag.observe(t[k], h, yd[k], yd[k + 1], interval_integral(every, h)):
            decided_at = t[k]
        lag.advance(h, u[k])
    return lag, decided_at


@pytest.mark.parametrize("tau", [0.02, 0.05])
def test_the_lag_of_a_first_order_actuator_is_found(tau):
    t, yd, u = _fly(tau)
    lag, at = _estimate(t, yd, u)
    assert at == pytest.approx(25.0)
    assert lag.tau == pytest.approx(tau, abs=1e-9), lag.reason
    assert "estimated from the data" in lag.reason


def test_without_a_lag_the_command_is_kept_and_passed_unchanged():
    t, yd, u = _fly(0.0)
    lag, _ = _estimate(t, yd, u)
    assert lag.tau == 0.0 and lag.index == 0, lag.reason
    # candidate 0 is the command itself, bit for bit, before and after the decision
    nodes = lag.nodes(0.01, np.array([0.3, -1.2, 7.0]))
    assert np.array_equal(lag.chosen(nodes), np.repeat(np.array([[0.3, -1.2, 7.0]]), 3, axis=0))


def test_noise_that_hides_the_lag_leaves_it_at_zero():
    t, yd, u = _fly(0.0, noise=0.05)
    lag, _ = _estimate(t, yd, u)
    assert lag.tau == 0.0, lag.reason


def test_the_filters_follow_the_exact_first_order_response():
    # state s₀ = 0, command 1 held: s(θh) = 1 - e^(-θh/τ) at the nodes, s(h) after advance
    lag = InputLag(1, 1, LagSettings(max=0.04, step=0.02))
    lag.state = np.zeros((3, 1))
    from controller.learning.irl import GAUSS_NODES

    nodes = lag.nodes(0.01, np.array([1.0]))
    assert np.array_equal(nodes[0, :, 0], np.ones(3))
    for j, tau in enumerate((0.02, 0.04), start=1):
        np.testing.assert_allclose(nodes[j, :, 0], 1 - np.exp(-0.01 * GAUSS_NODES / tau), rtol=1e-14)
    lag.advance(0.01, np.array([1.0]))
    np.testing.assert_allclose(lag.state[1:, 0], 1 - np.exp(-0.01 / np.array([0.02, 0.04])), rtol=1e-14)


def test_bad_settings_say_what_to_change():
    with pytest.raises(ValueError, match="step > 0"):
        LagSettings(step=0.0)
    with pytest.raises(ValueError, match="start < end"):
        LagSettings(start=30.0, end=25.0)


def _fly_disturbed(tau: float, d, seconds: float = 30.0, dt: float = 0.01, seed: int = 0, nonlinear: float = 0.0):
    """As :func:`_fly`, with an input of its own beside the constant: ÿ = -0.3 ẏ + 0.8 s + 0.1 + d(t) -
    nonlinear·ẏ|ẏ| (a quadratic drag; d held over each tick; scipy's exact discretisation of the linear part, the nonlinear
    term held too). Returns (t, ẏ, u)."""
    rng = np.random.default_rng(seed)
    A = np.array([[-0.3, 0.8], [0.0, -1.0 / tau]])
    B = np.array([[0.0, 1.0], [1.0 / tau, 0.0]])  # inputs: the command, and what enters the rate directly
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(2), 0), dt)
    n = int(round(seconds / dt))
    x = np.zeros((3, 2))
    yd, u = np.zeros((n + 1, 3)), np.zeros((n, 3))
    for k in range(n):
        u[k] = -1.5 * x[:, 0] + rng.normal(0, 1.0, 3)
        dk = d(k * dt)
        for i in range(3):
            x[i] = Ad @ x[i] + Bd @ np.array([u[k, i], 0.1 + dk[i] - nonlinear * x[i, 0] * abs(x[i, 0])])
        yd[k + 1] = x[:, 0]
    return dt * np.arange(n + 1), yd, u


def test_a_disturbance_that_comes_varies_and_goes_inside_the_fit_leaves_the_lag_found():
    def d(t):  # on at 12.35 s, off at 19.55 s, a slow sine meanwhile: a constant input would not hold it
        return (np.array([0.5, -0.4, 0.3]) + 0.2 * np.sin(0.3 * t)) if 12.35 <= t < 19.55 else np.zeros(3)

    t, yd, u = _fly_disturbed(0.03, d)
    lag, _ = _estimate(t, yd, u)
    assert lag.tau == pytest.approx(0.03, abs=1e-9), lag.reason
    assert lag.blocks_left_out >= 2  # the blocks it switched in (12 and 19)


def _estimate_terms(t, yd, u, optional=True):
    """The lag fit with known signals: each axis' ẏ|ẏ| at the interval's start, as held (the three shared
    by the axes' fits), optional or not."""
    lag = InputLag(3, 3, LagSettings(start=1.0, end=25.0), extra=3, optional=optional)
    for k in range(len(u)):
        h = t[k + 1] - t[k]
        every = lag.nodes(h, u[k])
        s = h * yd[k] * np.abs(yd[k])  # ∫s over the interval, the same for every candidate
        lag.observe(t[k], h, yd[k], yd[k + 1], interval_integral(every, h), np.repeat(s[None], len(every), 0))
        lag.advance(h, u[k])
    return lag


def test_known_terms_are_kept_only_where_the_data_need_them():
    def no_d(t):
        return np.zeros(3)

    linear = _estimate_terms(*_fly_disturbed(0.03, no_d))
    assert not linear.terms and "not kept" in linear.reason, linear.reason
    assert linear.tau == pytest.approx(0.03, abs=1e-9)
    bent = _estimate_terms(*_fly_disturbed(0.03, no_d, nonlinear=8.0))
    assert bent.terms and "known terms kept" in bent.reason, bent.reason
    assert bent.tau == pytest.approx(0.03, abs=1e-9)
    # not optional: the signals are in the fit whatever the data say
    assert _estimate_terms(*_fly_disturbed(0.03, no_d), optional=False).terms
