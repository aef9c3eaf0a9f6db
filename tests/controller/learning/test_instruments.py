"""The instruments' moments (controller/learning/instruments.py) against their definition, summed directly.

Where the measured signals lie exactly in the first stage's span, the prediction is exact and the
instruments' moments of a window are the weak-form integrals of the signals themselves: written out
here from WeakWindow's weights, one window at a time, with no FFT and no stacking."""

from __future__ import annotations

import numpy as np

from controller.learning.bases import quadratic_basis
from controller.learning.instruments import design, instrument_moments, project
from controller.learning.irl import GAUSS_NODES
from controller.learning.model_free import WeakWindow


def test_the_instrument_moments_are_the_weak_form_integrals_of_an_exactly_predicted_signal():
    rng = np.random.default_rng(1)
    dt, S, d = 0.01, 400, 3
    n, m = 2 * d, d
    win = WeakWindow(50, dt)
    node_t = (np.arange(S)[:, None] + GAUSS_NODES[None, :]) * dt
    freqs = np.array([0.3, 1.1, 2.5])
    amp = np.repeat(np.linspace(1.0, 2.0, S)[:, None], len(freqs), axis=1)  # a boost ramping in
    node_ref = np.stack([np.sin(0.4 * node_t[..., None] + np.arange(d)) * (k + 1) for k in range(3)], axis=2)
    D = design(node_t, freqs, node_ref, amp[:, None, :])
    coef = rng.normal(size=(D.shape[-1], n + m))
    node_y = D @ coef  # in the span: the first stage recovers it exactly
    starts = np.array([0, 7, 120, S - win.ticks])
    terms = np.array(quadratic_basis(n).terms)
    mom = instrument_moments(node_t, node_ref, node_y, starts, freqs, win, terms, starts * dt,
                             (starts + win.ticks) * dt, amp)
    for w, j in enumerate(starts):
        xi, u = node_y[j:j + win.ticks, :, :n], node_y[j:j + win.ticks, :, n:]
        acc, vel = node_ref[j:j + win.ticks, :, 2], node_ref[j:j + win.ticks, :, 1]
        k, kd = win.k, win.kd  # (ticks, G)
        crit = [-np.sum(kd * xi[..., a] * xi[..., b]) for a, b in terms]
        np.testing.assert_allclose(mom.critic[w], crit, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(mom.Sxx[w], np.einsum("tg,tgi,tgj->ij", k, xi, xi), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(mom.Sux[w], np.einsum("tg,tgi,tgj->ij", k, u, xi), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(mom.Sx[w], np.einsum("tg,tgi->i", k, xi), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(mom.Sxa[w], np.einsum("tg,tgi,tgj->ij", k, xi, acc), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(mom.Sxv[w], np.einsum("tg,tgi,tgj->ij", k, xi, vel), rtol=1e-7, atol=1e-9)


def test_least_squares_on_the_projections_is_the_instrumental_variable_estimate():
    rng = np.random.default_rng(2)
    X, Z = rng.normal(size=(200, 5)), rng.normal(size=(200, 5))
    C = rng.normal(size=200)
    Xp, Cp = project(Z, X, C)
    np.testing.assert_allclose(np.linalg.lstsq(Xp, Cp, rcond=None)[0], np.linalg.solve(Z.T @ X, Z.T @ C), rtol=1e-9)
