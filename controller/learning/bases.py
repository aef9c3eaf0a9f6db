"""Polynomial bases for the critic, actor and disturbance networks (SPEC §3, §6).

The paper's structures: critic 6-21-1 (the 21 quadratic monomials ξ_a ξ_b, a ≤ b), actor and
disturbance 6-6-3 (the 6 linear terms, a 6x3 weight matrix each). A basis of any total degrees
can be built the same way. Monomials are ordered lexicographically by their variable indices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations_with_replacement

import numpy as np


@dataclass(frozen=True)
class PolynomialBasis:
    """All monomials of ``dim`` variables whose total degree is in ``degrees``.

    ``terms[k]`` is the tuple of variable indices of monomial k (e.g. (0, 3) for ξ₀ξ₃).
    """

    dim: int
    degrees: tuple[int, ...]
    terms: tuple[tuple[int, ...], ...] = field(init=False)

    def __post_init__(self) -> None:
        if self.dim < 1 or not self.degrees or min(self.degrees) < 1:
            raise ValueError(f"basis needs dim >= 1 and degrees >= 1, got dim={self.dim}, degrees={self.degrees}")
        terms = tuple(t for d in sorted(set(self.degrees)) for t in combinations_with_replacement(range(self.dim), d))
        object.__setattr__(self, "terms", terms)

    @property
    def size(self) -> int:
        return len(self.terms)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """φ(x) for x of shape (dim,) -> (size,), or (k, dim) -> (k, size)."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:  # one point: the same products in floats (a float64 product is IEEE's in both)
            v = x.tolist()
            out = []
            for t in self.terms:
                p = v[t[0]]
                for i in t[1:]:
                    p = p * v[i]
                out.append(p)
            return np.array(out)
        cols = []
        for t in self.terms:
            v = x[..., t[0]]
            for i in t[1:]:
                v = v * x[..., i]
            cols.append(v)
        return np.stack(cols, axis=-1)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂φ/∂x at one point x (dim,) -> (size, dim)."""
        x = np.asarray(x, dtype=float)
        Jm = np.zeros((self.size, self.dim))
        for k, t in enumerate(self.terms):
            for pos, i in enumerate(t):
                rest = t[:pos] + t[pos + 1 :]
                Jm[k, i] += np.prod([x[j] for j in rest]) if rest else 1.0
        return Jm


def quadratic_basis(dim: int = 6) -> PolynomialBasis:
    """The paper's critic basis: ξ_a ξ_b, a ≤ b (21 terms for dim 6)."""
    return PolynomialBasis(dim, (2,))


def linear_basis(dim: int = 6) -> PolynomialBasis:
    """The paper's actor/disturbance basis: ξ_a (6 terms for dim 6)."""
    return PolynomialBasis(dim, (1,))


def critic_weights_to_P(basis: PolynomialBasis, w: np.ndarray) -> np.ndarray:
    """Critic weights of a quadratic basis -> symmetric P with V = ξᵀPξ (w_aa = P_aa, w_ab = 2 P_ab)."""
    if basis.degrees != (2,):
        raise ValueError("P is defined for a purely quadratic critic basis")
    P = np.zeros((basis.dim, basis.dim))
    for k, (a, b) in enumerate(basis.terms):
        if a == b:
            P[a, a] = w[k]
        else:
            P[a, b] = P[b, a] = 0.5 * w[k]
    return P


def P_to_critic_weights(basis: PolynomialBasis, P: np.ndarray) -> np.ndarray:
    """The inverse of :func:`critic_weights_to_P`."""
    if basis.degrees != (2,):
        raise ValueError("P is defined for a purely quadratic critic basis")
    return np.array([P[a, a] if a == b else 2.0 * P[a, b] for a, b in basis.terms])
