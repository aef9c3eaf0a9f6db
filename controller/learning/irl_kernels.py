"""Compiled per-interval quadrature for the Bellman regression (the learner's hot path).

The same mathematics as :func:`controller.learning.irl.subtick_moments` for linear actor and disturbance
bases (φ_a = φ_d = ξ, the paper's 6-6-3 structure), one control interval at a time, so a window's
integrals are accumulated tick by tick instead of in one burst at the window's end. Tested for
agreement with the numpy version.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _wrap(a):
    return math.pi - ((math.pi - a) % (2.0 * math.pi))


@njit(cache=True)
def accumulate_interval(h, y0, yd0, y1, yd1, u, refn, Fl, Gl_inv, Q, wrap, nodes, weights, Maa, Mua, Mvd, q):
    """Add one interval's 3-point Gauss contributions to the running window sums (in place).

    h [s]; y0, yd0, y1, yd1 (d,): plant samples at both ends; u (d,): input held over the interval;
    refn (G, 3, d): y_r, ẏ_r, ÿ_r at the nodes; Fl (d, 2d), Gl_inv (d, d): the rows of F that G acts
    on and the inverse of those rows of G; Q (2d, 2d); wrap (d,): 1 where the error is an angle;
    Maa (2d, 2d) += ∫ξξᵀ; Mua (d, 2d) += ∫uξᵀ; Mvd (d, 2d) += ∫vξᵀ; q (1,) += ∫ξᵀQξ.
    """
    d = y0.shape[0]
    n = 2 * d
    xi = np.empty(n)
    edd = np.empty(d)
    v = np.empty(d)
    y1u = np.empty(d)
    for i in range(d):
        y1u[i] = y0[i] + _wrap(y1[i] - y0[i]) if wrap[i] else y1[i]
    for g in range(nodes.shape[0]):
        x = nodes[g]
        x2 = x * x
        x3 = x2 * x
        h00, h10, h01, h11 = 2 * x3 - 3 * x2 + 1, x3 - 2 * x2 + x, -2 * x3 + 3 * x2, x3 - x2
        d00, d10, d01, d11 = 6 * x2 - 6 * x, 3 * x2 - 4 * x + 1, -6 * x2 + 6 * x, 3 * x2 - 2 * x
        e00, e10, e01, e11 = 12 * x - 6, 6 * x - 4, -12 * x + 6, 6 * x - 2
        for i in range(d):
            yy = h00 * y0[i] + h10 * h * yd0[i] + h01 * y1u[i] + h11 * h * yd1[i]
            yyd = (d00 * y0[i] + d01 * y1u[i]) / h + d10 * yd0[i] + d11 * yd1[i]
            yydd = (e00 * y0[i] + e01 * y1u[i]) / (h * h) + (e10 * yd0[i] + e11 * yd1[i]) / h
            e = yy - refn[g, 0, i]
            xi[i] = _wrap(e) if wrap[i] else e
            xi[d + i] = yyd - refn[g, 1, i]
            edd[i] = yydd - refn[g, 2, i]
        for i in range(d):
            acc = edd[i]
            for j in range(n):
                acc -= Fl[i, j] * xi[j]
            edd[i] = acc
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += Gl_inv[i, j] * edd[j]
            v[i] = acc - u[i]
        w = h * weights[g]
        qq = 0.0
        for a in range(n):
            for b in range(n):
                Maa[a, b] += w * xi[a] * xi[b]
                qq += xi[a] * Q[a, b] * xi[b]
        q[0] += w * qq
        for i in range(d):
            for a in range(n):
                Mua[i, a] += w * u[i] * xi[a]
                Mvd[i, a] += w * v[i] * xi[a]


def warm_up() -> None:
    """Compile (or load from the cache) the kernel now, not at the first learning tick of a flight."""
    d = 3
    z = np.zeros(d)
    accumulate_interval(0.01, z, z, z, z, z, np.zeros((3, 3, d)), np.zeros((d, 2 * d)), np.eye(d),
                        np.eye(2 * d), np.zeros(d, dtype=np.int64), np.array([0.1, 0.5, 0.9]),
                        np.array([0.3, 0.4, 0.3]), np.zeros((2 * d, 2 * d)), np.zeros((d, 2 * d)),
                        np.zeros((d, 2 * d)), np.zeros(1))


# --------------------------------------------------------------------------- model-free, weak form
@njit(cache=True)
def interpolate(h, y0, yd0, y1, yd1, refn, wrap, nodes, xi):
    """ξ at the Gauss nodes of one tick from measured samples, without amplifying their noise.

    ẏ is linear in the tick and y the trapezoid integral of ẏ from y0 (so no (y1 - y0)/h term: a
    position or angle noise never becomes a rate noise); y1 is not used. The reference is exact:
    refn (G, 3, d) = y_r, ẏ_r, ÿ_r at the nodes. ``wrap`` (d,): 1 where the error is an angle.
    Writes xi (G, 2d).
    """
    d = y0.shape[0]
    for g in range(nodes.shape[0]):
        s = nodes[g]
        for i in range(d):
            yd = (1.0 - s) * yd0[i] + s * yd1[i]
            y = y0[i] + 0.5 * s * h * ((2.0 - s) * yd0[i] + s * yd1[i])
            e = y - refn[g, 0, i]
            xi[g, i] = _wrap(e) if wrap[i] else e
            xi[g, d + i] = yd - refn[g, 1, i]


@njit(cache=True)
def accumulate_weak(xi, u, refn, slots, local, Wk, Wd, terms, crit, Sxx, Sux, Sx, Sxa, Sxv):
    """Add one tick's node values to the active windows (in place).

    xi (G, n), u (G, m), refn (G, 3, d): the tick's nodes; slots (nw,): the active windows' rows in
    the accumulators; local (nw,): the tick's index inside each of them; Wk, Wd (ticks, G): the test
    function's weights; terms (nc, 2): the critic's monomials ξ_a ξ_b. Accumulates
    crit[w] -= Σ Wd φ and Sxx, Sux, Sx, Sxa, Sxv [w] += Σ Wk (...).
    """
    G, n = xi.shape
    m = u.shape[1]
    d = refn.shape[2]
    nc = terms.shape[0]
    for r in range(slots.shape[0]):
        w = slots[r]
        j = local[r]
        for g in range(G):
            a = Wk[j, g]
            b = Wd[j, g]
            for c in range(nc):
                crit[w, c] -= b * xi[g, terms[c, 0]] * xi[g, terms[c, 1]]
            for p in range(n):
                xp = a * xi[g, p]
                Sx[w, p] += xp
                for q in range(n):
                    Sxx[w, p, q] += xp * xi[g, q]
                for k in range(d):
                    Sxa[w, p, k] += xp * refn[g, 2, k]
                    Sxv[w, p, k] += xp * refn[g, 1, k]
                for i in range(m):
                    Sux[w, i, p] += a * u[g, i] * xi[g, p]


def warm_up_model_free() -> None:
    """Compile (or load from the cache) the model-free kernels now."""
    G, d = 3, 3
    xi = np.zeros((G, 2 * d))
    z = np.zeros(d)
    interpolate(0.01, z, z, z, z, np.zeros((G, 3, d)), np.zeros(d, dtype=np.int64), GAUSS_NODES_K, xi)
    accumulate_weak(xi, np.zeros((G, d)), np.zeros((G, 3, d)), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64),
                    np.zeros((4, G)),
                    np.zeros((4, G)), np.zeros((1, 2), dtype=np.int64), np.zeros((1, 1)), np.zeros((1, 2 * d, 2 * d)),
                    np.zeros((1, d, 2 * d)), np.zeros((1, 2 * d)), np.zeros((1, 2 * d, d)), np.zeros((1, 2 * d, d)))


GAUSS_NODES_K = 0.5 * (1.0 + np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)]))
