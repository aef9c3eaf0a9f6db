"""Solvers of the Bellman regression Ξ W = C behind one interface (SPEC §6).

- :class:`R3F2` — recursive ridge regression with forgetting factor ρ ∈ (0, 1], prior Ŵ₀ and P₀ > 0:
  minimises ½ρᵏ‖W - Ŵ₀‖²_{P₀⁻¹} + ½Σ_ℓ ρ^{k-ℓ}(C_ℓ - Ξ_ℓ W)², O(n²) per row, no matrix inverse.
- :class:`BatchLS` — ordinary least squares over all rows (the prior work's solver).
- :class:`NormalizedGD` — Ŵ += α Ξᵀ(C - ΞŴ)/(1 + ΞΞᵀ)² ("GD-RL", the paper's comparison).

A solver is reset with a start point, fed rows one by one (or all at once) and read with
:attr:`weights`. New solvers are new classes with these four members; nothing else changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit


class Solver(Protocol):
    """Template: ``reset(n, w0)``, ``update(row, c)``, ``fit(Xi, C)``, ``weights``."""

    name: str

    def reset(self, n: int, w0: np.ndarray | None = None) -> None: ...

    def update(self, row: np.ndarray, c: float) -> None: ...

    def fit(self, Xi: np.ndarray, C: np.ndarray) -> None: ...

    @property
    def weights(self) -> np.ndarray: ...


@njit(cache=True)
def _downdate(P, Pr, sigma, rho):  # noqa: ANN001, ANN202 - compiled
    """P ← (P - Pr Prᵀ / σ) / ρ in place, each element as numpy's ``(P - np.outer(Pr, Pr) / sigma) / rho``
    computes it (one product, one quotient, one difference, one quotient: the same bits, no temporaries)."""
    n = Pr.shape[0]
    for i in range(n):
        a = Pr[i]
        for j in range(n):
            P[i, j] = (P[i, j] - a * Pr[j] / sigma) / rho


@dataclass
class R3F2:
    """Recursive ridge regression with forgetting factor (the paper's solver).

    rho: forgetting factor in (0, 1]; p0: prior covariance scale (P₀ = p0 I); w0 = prior Ŵ₀ (reset).
    Small p0 pulls hard towards Ŵ₀; large p0 (e.g. 1e4) is close to least squares.
    """

    rho: float = 1.0
    p0: float = 1e4
    name: str = "r3f2"

    def __post_init__(self) -> None:
        if not 0.0 < self.rho <= 1.0:
            raise ValueError(f"R3F2 forgetting factor rho must be in (0, 1], got {self.rho}")
        if not self.p0 > 0.0:
            raise ValueError(f"R3F2 prior covariance p0 must be > 0, got {self.p0}")
        self._w = np.zeros(0)
        self._P = np.zeros((0, 0))
        self.k = 0

    def reset(self, n: int, w0: np.ndarray | None = None) -> None:
        self._w = np.zeros(n) if w0 is None else np.array(w0, dtype=float)
        self._P = self.p0 * np.eye(n)
        self.k = 0

    def update(self, row: np.ndarray, c: float) -> None:
        P, w = self._P, self._w
        Pr = P @ row
        sigma = self.rho + row @ Pr
        e = c - row @ w
        self._w = w + Pr * (e / sigma)
        _downdate(P, Pr, float(sigma), self.rho)  # P ← (P - Pr Prᵀ / σ) / ρ
        self.k += 1

    def fit(self, Xi: np.ndarray, C: np.ndarray) -> None:
        for row, c in zip(Xi, C):
            self.update(row, float(c))

    @property
    def weights(self) -> np.ndarray:
        return self._w.copy()

    @property
    def covariance(self) -> np.ndarray:
        """P_k; its inverse is the (discounted) information matrix."""
        return self._P.copy()

    def excitation(self) -> float:
        """λ_min(P_k⁻¹): how much the data so far pin the weights down (0: a direction unseen)."""
        return float(1.0 / np.max(np.linalg.eigvalsh(0.5 * (self._P + self._P.T))))


def r3f2_batch(Xi: np.ndarray, C: np.ndarray, w0: np.ndarray, p0: float, rho: float) -> np.ndarray:
    """The closed form R3F2 reaches after all rows: the minimiser of its cost (for tests)."""
    k = len(C)
    disc = rho ** (k - 1 - np.arange(k))
    A = rho**k * np.eye(len(w0)) / p0 + Xi.T @ (disc[:, None] * Xi)
    b = rho**k * w0 / p0 + Xi.T @ (disc * C)
    return np.linalg.solve(A, b)


@dataclass
class BatchLS:
    """Least squares over every row so far (``lstsq``, minimum-norm where rank-deficient)."""

    name: str = "ls"

    def __post_init__(self) -> None:
        self._rows: list[np.ndarray] = []
        self._c: list[float] = []
        self._w = np.zeros(0)
        self._dirty = False

    def reset(self, n: int, w0: np.ndarray | None = None) -> None:
        self._rows, self._c = [], []
        self._w = np.zeros(n) if w0 is None else np.array(w0, dtype=float)
        self._dirty = False

    def update(self, row: np.ndarray, c: float) -> None:
        self._rows.append(np.asarray(row, dtype=float))
        self._c.append(float(c))
        self._dirty = True

    def fit(self, Xi: np.ndarray, C: np.ndarray) -> None:
        self._rows.extend(np.asarray(Xi, dtype=float))
        self._c.extend(float(c) for c in C)
        self._dirty = True

    @property
    def weights(self) -> np.ndarray:
        if self._dirty and self._rows:
            self._w = np.linalg.lstsq(np.array(self._rows), np.array(self._c), rcond=None)[0]
            self._dirty = False
        return self._w.copy()


@dataclass
class NormalizedGD:
    """Normalised gradient descent on each row: Ŵ += α Ξᵀ(C - ΞŴ) / (1 + ΞΞᵀ)² (SPEC §6's GD-RL)."""

    alpha: float = 0.5
    epochs: int = 1
    name: str = "gd"

    def __post_init__(self) -> None:
        if not self.alpha > 0:
            raise ValueError(f"GD step alpha must be > 0, got {self.alpha}")
        self._w = np.zeros(0)

    def reset(self, n: int, w0: np.ndarray | None = None) -> None:
        self._w = np.zeros(n) if w0 is None else np.array(w0, dtype=float)

    def update(self, row: np.ndarray, c: float) -> None:
        nrm = 1.0 + row @ row
        self._w = self._w + self.alpha * row * ((c - row @ self._w) / (nrm * nrm))

    def fit(self, Xi: np.ndarray, C: np.ndarray) -> None:
        for _ in range(self.epochs):
            for row, c in zip(Xi, C):
                self.update(row, float(c))

    @property
    def weights(self) -> np.ndarray:
        return self._w.copy()


SOLVERS = {"r3f2": R3F2, "ls": BatchLS, "gd": NormalizedGD}


def make_solver(name: str, **kw) -> Solver:  # noqa: ANN003
    """A fresh solver by name: 'r3f2', 'ls' or 'gd'."""
    try:
        return SOLVERS[name](**kw)
    except KeyError:
        raise ValueError(f"unknown solver {name!r}; choose one of {', '.join(SOLVERS)}") from None
