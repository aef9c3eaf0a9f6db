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

from dataclasses import dataclass

import numpy as np

from controller.bases import PolynomialBasis
from controller.games import Game


@dataclass(frozen=True)
class Bases:
    """Critic, actor and disturbance bases of one game."""

    critic: PolynomialBasis
    actor: PolynomialBasis
    disturbance: PolynomialBasis

    def n_weights(self, m: int) -> int:
        return self.critic.size + m * (self.actor.size + self.disturbance.size)


@dataclass
class WindowMoments:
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

    def __getitem__(self, idx) -> "WindowMoments":  # noqa: ANN001 - slice or index array
        return WindowMoments(*(getattr(self, f)[idx] for f in _FIELDS))

    @staticmethod
    def concat(parts: list["WindowMoments"]) -> "WindowMoments":
        if not parts:
            raise ValueError("no windows to concatenate")
        return WindowMoments(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


_FIELDS = ("dphi_c", "q_int", "Maa", "Mua", "Mdd", "Mvd", "t0", "t1")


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
