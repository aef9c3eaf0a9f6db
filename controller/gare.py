"""The exact solution of each game (SPEC §5): the game algebraic Riccati equation.

    Fᵀ P + P F + Q - P G R⁻¹ Gᵀ P + η⁻² P G Gᵀ P = 0,   u* = -K ξ,  K = R⁻¹GᵀP,   v* = L ξ,  L = η⁻²GᵀP

This is the ground truth every learner is checked against (never the learner against itself).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from controller.games import Game


class GareError(ValueError):
    """The game has no stabilising saddle-point solution for these costs."""


@dataclass(frozen=True)
class GareSolution:
    """P (n x n, symmetric positive definite), K (m x n, u = -K ξ), L (m x n, v = L ξ)."""

    P: np.ndarray
    K: np.ndarray
    L: np.ndarray
    residual: float  # max |GARE(P)|


def gare_residual(game: Game, P: np.ndarray) -> np.ndarray:
    """The left-hand side of the GARE at P (zero at the solution)."""
    F, G = game.F, game.G
    c = game.costs
    return F.T @ P + P @ F + c.Q - P @ G @ np.linalg.solve(c.R, G.T @ P) + (P @ G @ G.T @ P) / c.eta2


def solve_gare(game: Game) -> GareSolution:
    """Solve the GARE with scipy (indefinite-weight CARE with inputs [G, G], weights diag(R, -η² I))."""
    c = game.costs
    R_eig = np.linalg.eigvalsh(c.R)
    m = game.m
    B = np.hstack([game.G, game.G])
    Rb = sla.block_diag(c.R, -c.eta2 * np.eye(m))
    try:
        P = sla.solve_continuous_are(game.F, B, c.Q, Rb)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise GareError(
            f"{game.name} game: no stabilising GARE solution ({exc}); η² = {c.eta2} must exceed the "
            f"attenuation bound (R̂ eigenvalues {R_eig.min():.3g}..{R_eig.max():.3g} here)"
        ) from None
    P = 0.5 * (P + P.T)
    if np.min(np.linalg.eigvalsh(P)) <= 0:
        raise GareError(f"{game.name} game: GARE solution is not positive definite; raise η² or Q̂")
    K = np.linalg.solve(c.R, game.G.T @ P)
    L = game.G.T @ P / c.eta2
    return GareSolution(P, K, L, float(np.max(np.abs(gare_residual(game, P)))))


def policy_value(game: Game, K: np.ndarray) -> np.ndarray | None:
    """The game's value of the fixed policy u = -Kξ against the worst disturbance (D = G): P_K of
    (F - GK)ᵀP + P(F - GK) + Q + KᵀRK + η⁻² P G Gᵀ P = 0, the stabilising solution; ξ₀ᵀP_Kξ₀ is the
    worst-case cost from ξ₀. None where there is none (the closed loop unstable, or its attenuation
    not below η): no finite worst-case cost. At K = K* it is the GARE's P, the least of them."""
    c = game.costs
    A = game.F - game.G @ K
    if np.max(np.linalg.eigvals(A).real) >= 0:
        return None
    try:
        P = sla.solve_continuous_are(A, game.G, c.Q + K.T @ c.R @ K, -c.eta2 * np.eye(game.m))
    except (np.linalg.LinAlgError, ValueError):
        return None
    P = 0.5 * (P + P.T)
    return P if np.min(np.linalg.eigvalsh(P)) > 0 else None


def closed_loop(game: Game, K: np.ndarray, L: np.ndarray | None = None) -> np.ndarray:
    """F - G K (+ G L): the error dynamics under u = -K ξ (and v = L ξ)."""
    A = game.F - game.G @ K
    return A if L is None else A + game.G @ L


def relative_error(A: np.ndarray, B: np.ndarray) -> float:
    """‖A - B‖_F / ‖B‖_F: how the learned P and K are compared with the exact ones."""
    return float(np.linalg.norm(A - B) / np.linalg.norm(B))
