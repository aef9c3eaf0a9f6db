"""The off-policy integral Bellman regression (SPEC §6), built from measurable signals only.

For iteration j with target policies û = W_aᵀφ_a(ξ), v̂ = W_dᵀφ_d(ξ), ũ = u - û, ṽ = v - v̂, each
integration window [t, t+T] gives one linear equation Ξ·W = C in W = [W_c, vec W_a, vec W_d]:

    Ξ = [ φ_c(ξ(t+T)) - φ_c(ξ(t)),   2∫(ũᵀR) ⊗ φ_aᵀ dτ,   -2η² ∫ ṽᵀ ⊗ φ_dᵀ dτ ]
    C = -∫ (ξᵀQξ + ûᵀRû - η² v̂ᵀv̂) dτ

Everything that depends on j is linear in a few per-window moments (∫φ_aφ_aᵀ, ∫uφ_aᵀ, ∫φ_dφ_dᵀ,
∫vφ_dᵀ, ∫ξᵀQξ), so a window's samples are integrated once, when it arrives, and every policy
iteration rebuilds its rows from the moments in a few vectorised operations. ``vec`` stacks columns
(W_a is na x m; entry (i, k) sits at index i + na k).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from controller.games import Game
from controller.learning.bases import PolynomialBasis


@dataclass(frozen=True)
class Bases:
    """Critic, actor and disturbance bases of one game."""

    critic: PolynomialBasis
    actor: PolynomialBasis
    disturbance: PolynomialBasis

    def n_weights(self, m: int) -> int:
        return self.critic.size + m * (self.actor.size + self.disturbance.size)


class Stacked:
    """Per-window arrays of a dataclass, stacked along axis 0: index or slice them all, or concatenate."""

    def __getitem__(self, idx):  # noqa: ANN001, ANN204 - slice, mask or index array
        return type(self)(*(None if getattr(self, f.name) is None else getattr(self, f.name)[idx] for f in fields(self)))

    @classmethod
    def concat(cls, parts: list):  # noqa: ANN206
        """One of all parts' windows; an optional field (None in the first part) stays None."""
        if not parts:
            raise ValueError("no windows to concatenate")
        return cls(*(None if getattr(parts[0], f.name) is None else np.concatenate([getattr(p, f.name) for p in parts])
                     for f in fields(cls)))


@dataclass
class WindowMoments(Stacked):
    """Integrals over N integration windows (arrays stacked along axis 0).

    dphi_c (N, nc): φ_c(ξ(t+T)) - φ_c(ξ(t)); q_int (N,): ∫ξᵀQξ dτ; Maa (N, na, na): ∫φ_aφ_aᵀ;
    Mua (N, m, na): ∫uφ_aᵀ; Mdd (N, nd, nd): ∫φ_dφ_dᵀ; Mvd (N, m, nd): ∫vφ_dᵀ; t0, t1 (N,) [s].
    """

    dphi_c: np.ndarray
    q_int: np.ndarray
    Maa: np.ndarray
    Mua: np.ndarray
    Mdd: np.ndarray
    Mvd: np.ndarray
    t0: np.ndarray
    t1: np.ndarray

    def __len__(self) -> int:
        return len(self.q_int)


def trapezoid_weights(t: np.ndarray) -> np.ndarray:
    """Weights w with ∫f dt ≈ Σ w_k f(t_k) over the samples t (k,)."""
    t = np.asarray(t, dtype=float)
    dt = np.diff(t)
    w = np.zeros(len(t))
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def window_moments(
    t: np.ndarray, xi: np.ndarray, u: np.ndarray, v: np.ndarray, game: Game, bases: Bases
) -> WindowMoments:
    """Moments of one window from its samples (trapezoid rule): t (k,), xi (k, n), u (k, m), v (k, m)."""
    w = trapezoid_weights(t)
    pa = bases.actor(xi)
    pd = bases.disturbance(xi)
    pc0, pc1 = bases.critic(xi[0]), bases.critic(xi[-1])
    qx = np.einsum("ki,ij,kj->k", xi, game.costs.Q, xi)
    return WindowMoments(
        dphi_c=(pc1 - pc0)[None],
        q_int=np.array([w @ qx]),
        Maa=np.einsum("k,ki,kj->ij", w, pa, pa)[None],
        Mua=np.einsum("k,ki,kj->ij", w, u, pa)[None],
        Mdd=np.einsum("k,ki,kj->ij", w, pd, pd)[None],
        Mvd=np.einsum("k,ki,kj->ij", w, v, pd)[None],
        t0=np.array([t[0]]),
        t1=np.array([t[-1]]),
    )


def trajectory_moments(
    t: np.ndarray, xi: np.ndarray, u: np.ndarray, v: np.ndarray, samples_per_window: int, game: Game, bases: Bases
) -> WindowMoments:
    """Split a sampled trajectory into consecutive windows of ``samples_per_window`` intervals.

    Windows share their end samples (window k covers samples [kM, (k+1)M]). Vectorised over windows.
    """
    M = samples_per_window
    if M < 1:
        raise ValueError("a window needs at least one sample interval")
    N = (len(t) - 1) // M
    if N < 1:
        raise ValueError(f"{len(t)} samples make no window of {M} intervals")
    idx = np.arange(N)[:, None] * M + np.arange(M + 1)[None, :]  # (N, M+1)
    tw, xw, uw, vw = t[idx], xi[idx], u[idx], v[idx]
    dt = np.diff(tw, axis=1)
    w = np.zeros_like(tw)
    w[:, :-1] += 0.5 * dt
    w[:, 1:] += 0.5 * dt
    pa = bases.actor(xw)
    pd = bases.disturbance(xw)
    qx = np.einsum("nki,ij,nkj->nk", xw, game.costs.Q, xw)
    return WindowMoments(
        dphi_c=bases.critic(xw[:, -1]) - bases.critic(xw[:, 0]),
        q_int=np.einsum("nk,nk->n", w, qx),
        Maa=np.einsum("nk,nki,nkj->nij", w, pa, pa),
        Mua=np.einsum("nk,nki,nkj->nij", w, uw, pa),
        Mdd=np.einsum("nk,nki,nkj->nij", w, pd, pd),
        Mvd=np.einsum("nk,nki,nkj->nij", w, vw, pd),
        t0=tw[:, 0].copy(),
        t1=tw[:, -1].copy(),
    )


def lumped_disturbance(t: np.ndarray, xi: np.ndarray, u_int: np.ndarray, game: Game) -> np.ndarray:
    """Interval means of v from measured increments of ξ: the lower half of ξ̇ = Fξ + G(u + v)
    integrated over each interval [t_k, t_k+1) with u held:

        v̄_k = G_l⁻¹ [ (ξ_l(t_k+1) - ξ_l(t_k)) / h_k - F_l (ξ_k + ξ_k+1)/2 ] - u_k

    (G_l, F_l: the rows of G, F that G acts on; nominal model). It needs only sampled telemetry
    (velocities or Euler rates, and the reference), never the simulator's truth.
    """
    n = game.n
    rows = np.flatnonzero(np.any(game.G != 0, axis=1))
    Gl = game.G[rows]
    Fl = game.F[rows]
    h = np.diff(t)[:, None]
    dxl = (xi[1:, rows] - xi[:-1, rows]) / h
    mid = 0.5 * (xi[1:] + xi[:-1])
    rhs = dxl - mid @ Fl.T
    assert Gl.shape[0] == Gl.shape[1] and n == 2 * Gl.shape[0]
    return np.linalg.solve(Gl, rhs.T).T - u_int


class IntervalDisturbance:
    """:func:`lumped_disturbance` of one interval at a time, for a log's per-period estimate: the rows of
    G and F it needs are found once. Where G_l is diagonal (the paper's games) it divides by it."""

    def __init__(self, game: Game) -> None:
        rows = np.flatnonzero(np.any(game.G != 0, axis=1))
        self.rows = rows
        self.Gl = game.G[rows]
        self.FlT = np.ascontiguousarray(game.F[rows].T)
        d = np.diag(self.Gl)
        self.diag = d.copy() if np.array_equal(self.Gl, np.diag(d)) else None
        assert self.Gl.shape[0] == self.Gl.shape[1] and game.n == 2 * self.Gl.shape[0]

    def __call__(self, t0: float, t1: float, xi0: np.ndarray, xi1: np.ndarray, u: np.ndarray) -> np.ndarray:
        """v̄ [the game's input units] over [t0, t1) [s] from ξ at both ends, with u held."""
        r = self.rows
        rhs = (xi1[r] - xi0[r]) / (t1 - t0) - (0.5 * (xi1 + xi0)) @ self.FlT
        return (rhs / self.diag if self.diag is not None else np.linalg.solve(self.Gl, rhs)) - u


def bellman_rows(mom: WindowMoments, Wa: np.ndarray, Wd: np.ndarray, game: Game) -> tuple[np.ndarray, np.ndarray]:
    """Ξ (N, n_w) and C (N,) of the regression for target policies W_a (na x m), W_d (nd x m)."""
    R, eta2 = game.costs.R, game.costs.eta2
    N = len(mom)
    # 2 ∫ (ũᵀR) ⊗ φ_aᵀ = 2 R (∫uφ_aᵀ - W_aᵀ ∫φ_aφ_aᵀ), laid out so vec(W_a) (column-stacked) matches
    ua = 2.0 * np.einsum("ij,njk->nik", R, mom.Mua - np.einsum("ai,nab->nib", Wa, mom.Maa))
    vd = -2.0 * eta2 * (mom.Mvd - np.einsum("ai,nab->nib", Wd, mom.Mdd))
    Xi = np.concatenate([mom.dphi_c, ua.reshape(N, -1), vd.reshape(N, -1)], axis=1)
    # C = -∫ξᵀQξ - tr(W_a R W_aᵀ ∫φ_aφ_aᵀ) + η² tr(W_d W_dᵀ ∫φ_dφ_dᵀ)
    uRu = np.einsum("nab,ab->n", mom.Maa, Wa @ R @ Wa.T)
    vv = np.einsum("nab,ab->n", mom.Mdd, Wd @ Wd.T)
    C = -mom.q_int - uRu + eta2 * vv
    return Xi, C


def pack_weights(Wc: np.ndarray, Wa: np.ndarray, Wd: np.ndarray) -> np.ndarray:
    """[W_c, vec W_a, vec W_d] (column-stacked vec)."""
    return np.concatenate([Wc, Wa.T.reshape(-1), Wd.T.reshape(-1)])


def unpack_weights(w: np.ndarray, bases: Bases, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`pack_weights`: (W_c (nc,), W_a (na, m), W_d (nd, m))."""
    nc, na, nd = bases.critic.size, bases.actor.size, bases.disturbance.size
    Wc = w[:nc]
    Wa = w[nc : nc + na * m].reshape(m, na).T
    Wd = w[nc + na * m : nc + na * m + nd * m].reshape(m, nd).T
    return Wc, Wa, Wd


# --------------------------------------------------------------------------- sub-tick quadrature
#: 3-point Gauss-Legendre on [0, 1]: nodes and weights (exact for polynomials of degree 5)
GAUSS_NODES = 0.5 * (1.0 + np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)]))
GAUSS_WEIGHTS = 0.5 * np.array([5.0, 8.0, 5.0]) / 9.0


#: [s] how far an interval may be from the nominal period and still count as the nominal one (float
#: rounding of a regular clock); beyond it, a learner told that the stamps are the sample instants
#: (``stamped``) retimes the interval
REGULAR = 1e-9


@lru_cache(maxsize=64)
def _retime_basis(dt: float, h: float, start: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Lagrange bases (G, 4) and (G, 3) from the known points of a nominal interval dt to the Gauss
    nodes of one of h that begins ``start`` later: cached, since a vehicle's intervals take a few
    values (PX4: 4, 8, 12, 16 ms)."""
    tau, new = dt * GAUSS_NODES, start + h * GAUSS_NODES
    out = []
    for x in (np.concatenate([[0.0], tau]), tau):
        B = np.ones((len(new), len(x)))
        for j in range(len(x)):
            for k in range(len(x)):
                if k != j:
                    B[:, j] *= (new - x[k]) / (x[j] - x[k])
        out.append(B)
    return out[0], out[1]


def retime_nodes(ref: np.ndarray, nodes: np.ndarray, dt: float, h: float, start: float = 0.0) -> np.ndarray:
    """The reference at the Gauss nodes of an interval of h [s], from its values at t and at the nodes
    of the nominal interval dt [s] that were computed before the interval's end was known.

    ref (2, d): y_r, ẏ_r at t; nodes (G, 3, d): y_r, ẏ_r, ÿ_r at t + dt·GAUSS_NODES. Each is the
    polynomial through what is known (y_r and ẏ_r: t and the three nodes, cubic; ÿ_r: the nodes,
    quadratic), evaluated at t + start + h·GAUSS_NODES: exact for references of those degrees, and for
    a smooth one (the figure eight) within 1e-9 of it for start + h up to 5·dt (measured). Returns (G, 3, d).
    """
    nodes = np.asarray(nodes, dtype=float)
    ref = np.asarray(ref, dtype=float)
    B4, B3 = _retime_basis(float(dt), float(h), float(start))
    out = np.empty_like(nodes)
    for q in range(2):
        out[:, q] = B4 @ np.concatenate([ref[q][None], nodes[:, q]], axis=0)
    out[:, 2] = B3 @ nodes[:, 2]
    return out


def hermite(y0: np.ndarray, yd0: np.ndarray, y1: np.ndarray, yd1: np.ndarray, h: float, s: np.ndarray):
    """Cubic Hermite through (y0, ẏ0) at 0 and (y1, ẏ1) at h, evaluated at offsets s (G,).

    y* are (..., d); returns y, ẏ, ÿ of shape (..., G, d).
    """
    x = (s / h)[:, None]  # (G, 1)
    y0, yd0, y1, yd1 = (a[..., None, :] for a in (y0, yd0, y1, yd1))
    h00, h10, h01, h11 = 2 * x**3 - 3 * x**2 + 1, x**3 - 2 * x**2 + x, -2 * x**3 + 3 * x**2, x**3 - x**2
    d00, d10, d01, d11 = 6 * x**2 - 6 * x, 3 * x**2 - 4 * x + 1, -6 * x**2 + 6 * x, 3 * x**2 - 2 * x
    e00, e10, e01, e11 = 12 * x - 6, 6 * x - 4, -12 * x + 6, 6 * x - 2
    y = h00 * y0 + h10 * h * yd0 + h01 * y1 + h11 * h * yd1
    yd = (d00 * y0 + d01 * y1) / h + d10 * yd0 + d11 * yd1
    ydd = (e00 * y0 + e01 * y1) / h**2 + (e10 * yd0 + e11 * yd1) / h
    return y, yd, ydd


def subtick_moments(
    t: np.ndarray,
    y: np.ndarray,
    yd: np.ndarray,
    u_int: np.ndarray,
    ref: np.ndarray,
    ref_nodes: np.ndarray,
    game: Game,
    bases: Bases,
    wrap: tuple[int, ...] = (),
) -> WindowMoments:
    """One window's moments with the integrals taken *inside* each tick (3-point Gauss).

    ξ = [y - y_r; ẏ - ẏ_r]. The plant's y, ẏ are known at the ticks only: between them they are
    the cubic Hermite through (y, ẏ) at both ends (so ÿ is linear in the tick and averages to the
    measured increment). The reference is the controller's own and known exactly inside the tick.
    v(τ) = G_l⁻¹[ë(τ) - F_l ξ(τ)] - u_k then carries the fast reference part exactly.

    t (M+1,), y, yd (M+1, d): plant samples; u_int (M, m): held inputs; ref (M+1, 2, d): y_r, ẏ_r
    at the ticks; ref_nodes (M, G, 3, d): y_r, ẏ_r, ÿ_r at t_k + h GAUSS_NODES; ``wrap``: indices of
    angle components whose error is wrapped to (-π, π].
    """
    from controller.frames import wrap_pi

    M = len(t) - 1
    h = np.diff(t)  # (M,)
    yy = np.array(y, dtype=float)
    for i in wrap:  # unwrap the plant's angle so the interpolation never crosses ±π
        yy[:, i] = np.unwrap(yy[:, i])
    xi_t = np.concatenate([yy - ref[:, 0], yd - ref[:, 1]], axis=1)
    for i in wrap:
        xi_t[:, i] = wrap_pi(xi_t[:, i])
    hh = float(h[0])
    if np.max(np.abs(h - hh)) > 1e-9:
        raise ValueError("sub-tick quadrature needs a constant control period")
    s = hh * GAUSS_NODES
    yg, ydg, yddg = hermite(yy[:-1], yd[:-1], yy[1:], yd[1:], hh, s)  # (M, G, d)
    e = yg - ref_nodes[:, :, 0]
    for i in wrap:
        e[..., i] = wrap_pi(e[..., i])
    xg = np.concatenate([e, ydg - ref_nodes[:, :, 1]], axis=-1)  # (M, G, n)
    rows = np.flatnonzero(np.any(game.G != 0, axis=1))
    Gl, Fl = game.G[rows], game.F[rows]
    edd = yddg - ref_nodes[:, :, 2]
    vg = np.linalg.solve(Gl, (edd - xg @ Fl.T).reshape(-1, len(rows)).T).T.reshape(M, len(GAUSS_NODES), -1)
    vg = vg - u_int[:, None, :]
    wg = h[:, None] * GAUSS_WEIGHTS[None, :]  # (M, G)
    pa, pd = bases.actor(xg), bases.disturbance(xg)
    qx = np.einsum("kgi,ij,kgj->kg", xg, game.costs.Q, xg)
    return WindowMoments(
        dphi_c=(bases.critic(xi_t[-1]) - bases.critic(xi_t[0]))[None],
        q_int=np.array([np.sum(wg * qx)]),
        Maa=np.einsum("kg,kgi,kgj->ij", wg, pa, pa)[None],
        Mua=np.einsum("kg,ki,kgj->ij", wg, u_int, pa)[None],
        Mdd=np.einsum("kg,kgi,kgj->ij", wg, pd, pd)[None],
        Mvd=np.einsum("kg,kgi,kgj->ij", wg, vg, pd)[None],
        t0=np.array([t[0]]),
        t1=np.array([t[-1]]),
    )
