"""The model-free off-policy Bellman regression (SPEC §6, amended): no F, no G, no vehicle file.

For a game ξ̇ = Fξ + G(u + v) whose disturbance enters through the control channel (D = G), with
F, G unknown, the critic V = ξᵀPξ of target policies u = -Kʲξ, v = Lʲξ satisfies along *any*
measured trajectory (off-policy: u is whatever was applied)

    dV/dt = -ξᵀ(Q + KʲᵀRKʲ - η²LʲᵀLʲ)ξ + 2ξᵀMᵀ(u + (Kʲ - Lʲ)ξ) - 2ξᵀP_l ÿ_r + 2ξᵀN ẏ_r + 2ξᵀb

with M = GᵀP (then Kʲ⁺¹ = R⁻¹M and, because D = G, Lʲ⁺¹ = η⁻²M), P_l the columns of P that act on
the lower half of ξ (the rates), and ξ = [y - y_r; ẏ - ẏ_r]. What the model used to supply is now an
unknown or a known signal:

- ÿ_r enters ë = ÿ - ÿ_r with coefficient -1 by definition of the error: kinematics, not a model; the
  term goes onto P's regressors;
- the plant's damping of the *absolute* rate couples the reference rate ẏ_r in with an unknown 6 x d
  matrix N (= P_l F_ll), learned with the rest;
- a constant unknown input (a hover-thrust error from a wrong mass, a steady wind, a sensor offset)
  gives 2ξᵀb with an unknown b (= P_l c).

The identity is used in *weak form* (a modulating function): multiplied by a smooth bump k(τ) that
vanishes at both ends of the window and integrated, dV/dt becomes -∫k'V dτ, so no regressor is a
difference of two noisy end samples; every column is an integral that averages measurement noise.
Unknowns θ = [W_c (critic), M (m x n, row-major), N (n x d, row-major), b (n)]. Pure functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.games import Costs
from controller.learning.bases import PolynomialBasis, critic_weights_to_P
from controller.learning.irl import GAUSS_NODES, GAUSS_WEIGHTS, Stacked


@dataclass(frozen=True)
class WeakWindow:
    """The test function of a window of ``ticks`` control periods of ``dt`` [s]: k(τ) = (π/2) sin(πτ/T).

    ``k`` and ``kd`` (ticks, G) are the quadrature weights h·w_g·k(τ) and h·w_g·k'(τ) at the Gauss
    nodes of every tick (so ∫k dτ = T: a weighted mean that keeps the units of a plain integral).
    """

    ticks: int
    dt: float

    def __post_init__(self) -> None:
        if self.ticks < 4 or not self.dt > 0:
            raise ValueError(f"a weak-form window needs >= 4 ticks and dt > 0, got {self.ticks}, {self.dt}")

    @property
    def T(self) -> float:
        return self.ticks * self.dt

    @property
    def tau(self) -> np.ndarray:
        """Node times since the window start (ticks, G) [s]."""
        return (np.arange(self.ticks)[:, None] + GAUSS_NODES[None, :]) * self.dt

    @property
    def k(self) -> np.ndarray:
        return self.dt * GAUSS_WEIGHTS[None, :] * (0.5 * math.pi) * np.sin(math.pi * self.tau / self.T)

    @property
    def kd(self) -> np.ndarray:
        return self.dt * GAUSS_WEIGHTS[None, :] * (0.5 * math.pi**2 / self.T) * np.cos(math.pi * self.tau / self.T)

    def weights_at(self, tau0: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """``k`` and ``kd`` of one interval of h [s] that starts tau0 (nw,) [s] into each window, for
        samples at irregular instants: (nw, G) each, zero past T (k is continuous there: it vanishes)."""
        tau = np.asarray(tau0, dtype=float)[:, None] + h * GAUSS_NODES[None, :]
        inside = tau <= self.T
        k = h * GAUSS_WEIGHTS[None, :] * (0.5 * math.pi) * np.sin(math.pi * tau / self.T)
        kd = h * GAUSS_WEIGHTS[None, :] * (0.5 * math.pi**2 / self.T) * np.cos(math.pi * tau / self.T)
        return np.where(inside, k, 0.0), np.where(inside, kd, 0.0)


@dataclass
class MFMoments(Stacked):
    """Weak-form integrals of N windows (stacked along axis 0), ξ (n,), u (m,), reference (d,).

    critic (N, nc): -∫k'φ_c(ξ); Sxx (N, n, n): ∫kξξᵀ; Sux (N, m, n): ∫kuξᵀ; Sx (N, n): ∫kξ;
    Sxa (N, n, d): ∫kξÿ_rᵀ; Sxv (N, n, d): ∫kξẏ_rᵀ; t0, t1 (N,) [s]; Sxs (N, n, q): ∫kξsᵀ of the
    known signals s (controller/learning/known_terms.py), or None without them; Sxt (N, n): ∫kξτ with τ [s] since
    the window began (controller/learning/unknown_input.py), or None.
    """

    critic: np.ndarray
    Sxx: np.ndarray
    Sux: np.ndarray
    Sx: np.ndarray
    Sxa: np.ndarray
    Sxv: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    Sxs: np.ndarray | None = None
    Sxt: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t0)


@dataclass(frozen=True)
class Layout:
    """Where each unknown sits in θ: critic (nc), M (m·n, row-major), N (n·d, row-major), b (n)."""

    critic: PolynomialBasis
    m: int

    @property
    def n(self) -> int:
        return self.critic.dim

    @property
    def d(self) -> int:
        return self.n - self.m

    @property
    def size(self) -> int:
        nc, n, m, d = self.critic.size, self.n, self.m, self.d
        return nc + m * n + n * d + n

    def split(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """θ -> (W_c (nc,), M (m, n), N (n, d), b (n,))."""
        nc, n, m, d = self.critic.size, self.n, self.m, self.d
        i = nc
        Wc = theta[:nc]
        M = theta[i:i + m * n].reshape(m, n)
        i += m * n
        N = theta[i:i + n * d].reshape(n, d)
        i += n * d
        return Wc, M, N, theta[i:i + n]

    def pack(self, Wc: np.ndarray, M: np.ndarray, N: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.concatenate([Wc, np.ravel(M), np.ravel(N), b])

    def gains(self, theta: np.ndarray, costs: Costs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, K, L) of θ: K = R⁻¹M, L = η⁻²M (D = G)."""
        Wc, M, _, _ = self.split(theta)
        return critic_weights_to_P(self.critic, Wc), np.linalg.solve(costs.R, M), M / costs.eta2

    @property
    def core(self) -> tuple[int, ...]:
        """Indices of the game's weights (W_c, M) in θ; the rest (N, b) are nuisance unknowns."""
        return tuple(range(self.critic.size + self.m * self.n))

    def nuisance(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        _, _, N, b = self.split(theta)
        return {"N": N, "b": b}

    def rows(self, mom: "MFMoments", K: np.ndarray, L: np.ndarray, costs: Costs,
             bias: "NoiseBias | None" = None) -> tuple[np.ndarray, np.ndarray]:
        return mf_rows(mom, K, L, costs, self, bias, self._ref_map)

    @property
    def _ref_map(self) -> np.ndarray:
        return reference_to_critic(self.critic, self.m)


def reference_to_critic(basis: PolynomialBasis, m: int) -> np.ndarray:
    """T (nc, n, d) with ⟨P_l, S⟩ = Σ_c W_c Σ_ak T[c, a, k] S[a, k] for S (n, d), P_l = P[:, n-d+k]."""
    n = basis.dim
    d = m
    lo = n - d
    T = np.zeros((basis.size, n, d))
    for c, (a, b) in enumerate(basis.terms):
        half = 1.0 if a == b else 0.5  # W_c = P_aa, or 2 P_ab
        if b >= lo:
            T[c, a, b - lo] += half
        if a >= lo and a != b:
            T[c, b, a - lo] += half
    return T


@dataclass(frozen=True)
class NoiseBias:
    """Expected measurement-noise part of ∫kξξᵀ (n, n) and ∫kuξᵀ (m, n) in one window (first order)."""

    Sxx: np.ndarray
    Sux: np.ndarray

    @staticmethod
    def zero(n: int, m: int) -> "NoiseBias":
        return NoiseBias(np.zeros((n, n)), np.zeros((m, n)))


def noise_bias(sigma: np.ndarray, c_un: np.ndarray, window: WeakWindow) -> NoiseBias:
    """The first-order noise terms of a window for white sample noise of covariance ``sigma`` on
    [y; ẏ] (n x n) and input-noise covariance ``c_un`` = E[u_k n_kᵀ] (m x n), under the interpolation
    of :func:`controller.learning.irl_kernels.interpolate` (ẏ linear in the tick, y the trapezoid of ẏ)."""
    n = sigma.shape[0]
    d = n // 2
    I, Z = np.eye(d), np.zeros((d, d))
    h = window.dt
    wsum = window.k.sum(axis=0)  # (G,): the weight of node g summed over the window's ticks
    Sxx = np.zeros((n, n))
    Sux = np.zeros((c_un.shape[0], n))
    for g, s in enumerate(GAUSS_NODES):
        A = np.block([[I, (s * h / 2) * (2 - s) * I], [Z, (1 - s) * I]])  # weights of the tick's first sample
        B = np.block([[Z, (s * h / 2) * s * I], [Z, s * I]])  # and of its second
        Sxx += wsum[g] * (A @ sigma @ A.T + B @ sigma @ B.T)
        Sux += wsum[g] * (c_un @ A.T)
    return NoiseBias(Sxx, Sux)


def mf_rows(mom: MFMoments, K: np.ndarray, L: np.ndarray, costs: Costs, layout: Layout,
            bias: NoiseBias | None = None, ref_map: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ξ (N, θ) and C (N,) of the weak-form Bellman identity for target gains K (u = -Kξ), L (v = Lξ)."""
    N = len(mom)
    Sxx, Sux = mom.Sxx, mom.Sux
    if bias is not None:
        Sxx = Sxx - bias.Sxx
        Sux = Sux - bias.Sux
    T = reference_to_critic(layout.critic, layout.m) if ref_map is None else ref_map
    critic = mom.critic + 2.0 * np.einsum("cak,nak->nc", T, mom.Sxa)
    G = Sux + np.einsum("ij,njk->nik", K - L, Sxx)  # ∫k (u + (K - L)ξ) ξᵀ
    Xi = np.concatenate([critic, -2.0 * G.reshape(N, -1), -2.0 * mom.Sxv.reshape(N, -1), -2.0 * mom.Sx], axis=1)
    Qj = costs.Q + K.T @ costs.R @ K - costs.eta2 * L.T @ L
    C = -np.einsum("ij,nij->n", Qj, Sxx)
    return Xi, C


@dataclass(frozen=True)
class AxesLayout:
    """The same regression with one game per axis (i = x, y, z or roll, pitch, yaw): ξ_i = [e_i, ė_i].

    Where the plant's axes are decoupled (diagonal inertia and damping; the position game's virtual
    input is per axis by construction) the game is three independent 2-state games: P block-diagonal,
    K, L diagonal per axis. Each window then gives one equation *per axis*, with its own cost, in 9
    unknowns per axis [W_c (3), M_i (2), N_i (2), b_i (2)]: three times the equations for 27 unknowns
    instead of one for 63, and no cross-axis weight for the data to be weak in.

    ``q`` known signals (controller/learning/known_terms.py) add 2q nuisance unknowns per axis, Λ_a = P_a,l Γ_a:
    their coefficients in the axis' acceleration, seen through its critic; with ``cols`` (the signal
    columns of each axis) axis a takes only its own, 2·len(cols[a]) nuisances.
    """

    m: int = 3
    q: int = 0
    cols: tuple[tuple[int, ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.cols is not None and (len(self.cols) != self.m or any(not 0 <= j < self.q for c in self.cols for j in c)):
            raise ValueError(f"known-signal columns must be {self.m} tuples of indices below {self.q}, got {self.cols}")

    def signals(self, a: int) -> list[int]:
        """The known-signal columns axis a takes."""
        return list(range(self.q)) if self.cols is None else list(self.cols[a])

    def axis_size(self, a: int) -> int:
        """Unknowns of axis a: W_c (3), M_a (2), N_a (2), b_a (2), 2 per known signal it takes."""
        return 9 + 2 * len(self.signals(a))

    def offset(self, a: int) -> int:
        """Where axis a's unknowns begin in θ."""
        return sum(self.axis_size(b) for b in range(a))

    @property
    def size(self) -> int:
        return self.offset(self.m)

    @property
    def core(self) -> tuple[int, ...]:
        """Indices of the game's weights (W_c, M) in θ; the rest (N, b) are nuisance unknowns."""
        return tuple(self.offset(a) + k for a in range(self.m) for k in range(5))

    def rows(self, mom: MFMoments, K: np.ndarray, L: np.ndarray, costs: Costs,
             bias: NoiseBias | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ξ (N·m, size) and C (N·m,): window w's equation for axis a is row w·m + a."""
        N, m = len(mom), self.m
        Sxx, Sux = mom.Sxx, mom.Sux
        if bias is not None:
            Sxx = Sxx - bias.Sxx
            Sux = Sux - bias.Sux
        Xi = np.zeros((N, m, self.size))
        C = np.zeros((N, m))
        for a in range(m):
            ix = [a, m + a]
            S2 = Sxx[:, ix][:, :, ix]  # (N, 2, 2)
            k2, l2 = K[a, ix], L[a, ix]
            # critic: -∫k'φ for the monomials e², eė, ė² of this axis, plus 2⟨P_l, ∫ξ ÿ_r⟩
            crit = mom.critic[:, [_monomial(a, a, m), _monomial(a, m + a, m), _monomial(m + a, m + a, m)]]
            sxa = mom.Sxa[:, ix, a]  # (N, 2): ∫k ξ_i ÿ_r,a over the axis' two components
            crit = crit + 2.0 * np.einsum("ck,nk->nc", _AXIS_REF, sxa)
            G = Sux[:, a, ix] + np.einsum("j,njk->nk", k2 - l2, S2)  # ∫k (u_a + (k - l)·ξ_a) ξ_aᵀ
            o = self.offset(a)
            Xi[:, a, o:o + 3] = crit
            Xi[:, a, o + 3:o + 5] = -2.0 * G
            Xi[:, a, o + 5:o + 7] = -2.0 * mom.Sxv[:, ix, a]
            Xi[:, a, o + 7:o + 9] = -2.0 * mom.Sx[:, ix]
            sig = self.signals(a)
            if sig:
                Xi[:, a, o + 9:o + 9 + 2 * len(sig)] = -2.0 * mom.Sxs[:, ix][:, :, sig].reshape(N, 2 * len(sig))
            Qa = costs.Q[np.ix_(ix, ix)] + costs.R[a, a] * np.outer(k2, k2) - costs.eta2 * np.outer(l2, l2)
            C[:, a] = -np.einsum("ij,nij->n", Qa, S2)
        return Xi.reshape(N * m, self.size), C.reshape(N * m)

    def gains(self, theta: np.ndarray, costs: Costs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P (2m, 2m), K, L (m, 2m)) of θ: block-diagonal per axis."""
        m = self.m
        P = np.zeros((2 * m, 2 * m))
        M = np.zeros((m, 2 * m))
        for a in range(m):
            o = self.offset(a)
            w = theta[o:o + 5]
            ix = [a, m + a]
            P[np.ix_(ix, ix)] = [[w[0], 0.5 * w[1]], [0.5 * w[1], w[2]]]
            M[a, ix] = w[3:5]
        return P, np.linalg.solve(costs.R, M), M / costs.eta2

    def nuisance(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        o = [self.offset(a) for a in range(self.m)]
        out = {"N": np.array([theta[k + 5:k + 7] for k in o]), "b": np.array([theta[k + 7:k + 9] for k in o])}
        if self.q:  # (m, 2q) with every axis taking every signal; else (Σ 2·len(cols[a]),), axis after axis
            lam = [theta[k + 9:k + self.axis_size(a)] for a, k in enumerate(o)]
            out["Lambda"] = np.array(lam) if self.cols is None else np.concatenate(lam)
        return out

    def pack(self, P: np.ndarray, M: np.ndarray, N: np.ndarray, b: np.ndarray) -> np.ndarray:
        """θ from a P (2m, 2m), M (m, 2m), N (2m, m) and b (2m,) (their per-axis parts only)."""
        m = self.m
        out = []
        for a in range(m):
            out += [P[a, a], 2.0 * P[a, m + a], P[m + a, m + a], M[a, a], M[a, m + a], N[a, a], N[m + a, a], b[a], b[m + a]]
            out += [0.0] * (2 * len(self.signals(a)))  # a linear game's known-signal coefficients are zero
        return np.array(out)


#: e², eė, ė² of one axis: W_c = P_ee, 2 P_eė, P_ėė; ⟨P_l, S⟩ for P_l = [P_eė; P_ėė] -> W_c coefficients
_AXIS_REF = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 1.0]])


def _monomial(a: int, b: int, m: int) -> int:
    """Index of ξ_a ξ_b (a <= b) in the quadratic basis of 2m variables."""
    n = 2 * m
    return sum(n - i for i in range(a)) + (b - a)


def exact_theta(P: np.ndarray, G: np.ndarray, F: np.ndarray, layout: "Layout | AxesLayout",
                c: np.ndarray | None = None) -> np.ndarray:
    """θ of a known game in either layout (evaluation and tests only): W_c of P, M = GᵀP, N = P_l F_ll,
    b = P_l c (F, G: the game's matrices; c: a constant input, default none)."""
    n = P.shape[0]
    d = n // 2
    Pl = P[:, n - d:]
    b = np.zeros(n) if c is None else Pl @ c
    N = Pl @ F[n - d:, n - d:]
    if isinstance(layout, AxesLayout):
        return layout.pack(P, G.T @ P, N, b)
    from controller.learning.bases import P_to_critic_weights

    return layout.pack(P_to_critic_weights(layout.critic, P), G.T @ P, N, b)
