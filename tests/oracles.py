"""Oracles the tests compute themselves, not with the code under test: the exact solution of each
game, and the learner iterations a flight log holds.

The matrices come from a vehicle file's numbers (SPEC §4): position ξ̇ = F₁ξ + G₁(u + v) with
F₁ = [[0, I], [0, -K_ζ/m]], G₁ = [0; βI] (β: newtons made per newton the companion asks for, scaled
by the mass the companion believes over the plant's); attitude F₂ = [[0, I], [0, -J⁻¹K_ϑ]],
G₂ = [0; J⁻¹ diag(s_τ)]. The costs are SPEC §3's: Q = 1.2 I₆, R = 1.4 I₃, η² = 5.

The zero-sum H∞ game's GARE, Fᵀ P + P F + Q - P (G R⁻¹ Gᵀ - η⁻² G Gᵀ) P = 0, is solved through the
stable invariant subspace of its Hamiltonian (an ordered real Schur form), not with
controller.gare (which solves it as an indefinite-weight CARE with scipy's solve_continuous_are).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import scipy.linalg as sla

Q = 1.2 * np.eye(6)
R = 1.4 * np.eye(3)
ETA2 = 5.0


def position_matrices(body, beta: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    Z, I = np.zeros((3, 3)), np.eye(3)
    F = np.block([[Z, I], [Z, -np.diag(np.asarray(body.drag_translational, float)) / body.mass]])
    return F, np.vstack([Z, beta * I])


def attitude_matrices(body, torque_scale=1.0) -> tuple[np.ndarray, np.ndarray]:
    Z, I = np.zeros((3, 3)), np.eye(3)
    Jinv = np.diag(1.0 / np.asarray(body.inertia, float))
    F = np.block([[Z, I], [Z, -Jinv @ np.diag(np.asarray(body.drag_rotational, float))]])
    return F, np.vstack([Z, Jinv @ np.diag(np.broadcast_to(np.asarray(torque_scale, float), 3))])


def matrices(body, game: str, beta: float = 1.0, torque_scale=1.0) -> tuple[np.ndarray, np.ndarray]:
    return position_matrices(body, beta) if game == "position" else attitude_matrices(body, torque_scale)


def gare(F: np.ndarray, G: np.ndarray, Q: np.ndarray = Q, R: np.ndarray = R,
         eta2: float = ETA2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, K, L) of the saddle point: u* = -Kξ, K = R⁻¹GᵀP; v* = Lξ, L = η⁻²GᵀP."""
    n = F.shape[0]
    S = G @ np.linalg.solve(R, G.T) - G @ G.T / eta2
    H = np.block([[F, -S], [-Q, -F.T]])
    _, Z, sdim = sla.schur(H, output="real", sort="lhp")
    assert sdim == n, "the Hamiltonian has no n-dimensional stable subspace: no saddle point"
    P = np.linalg.solve(Z[:n, :n].T, Z[n:, :n].T).T  # Z₂₁ Z₁₁⁻¹
    P = 0.5 * (P + P.T)
    residual = F.T @ P + P @ F + Q - P @ S @ P
    assert np.max(np.abs(residual)) < 1e-9 * max(1.0, np.max(np.abs(P))), "not a GARE solution"
    assert np.min(np.linalg.eigvalsh(P)) > 0
    K = np.linalg.solve(R, G.T @ P)
    L = G.T @ P / eta2
    assert np.all(np.linalg.eigvals(F - G @ K + G @ L).real < 0), "not the stabilising solution"
    return P, K, L


def relative_error(A, B) -> float:
    """‖A - B‖_F / ‖B‖_F."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    return float(np.linalg.norm(A - B) / np.linalg.norm(B))


def logged_iterations(path: str | Path) -> dict[str, list[dict]]:
    """The learner iterations a flight log holds, per game, as the flight wrote them (without their
    "game" key), read with the mcap library."""
    from mcap.reader import make_reader

    out: dict[str, list[dict]] = {"position": [], "attitude": []}
    with open(path, "rb") as fh:
        for _, _, m in make_reader(fh).iter_messages(topics=["/learner/position/iteration",
                                                              "/learner/attitude/iteration"], log_time_order=False):
            d = json.loads(m.data)
            out[d.pop("game")].append(d)
    return out


def same_iterations(a: list[dict], b: list[dict]) -> bool:
    """Bit for bit: as many iterations, the same keys and the same JSON text for every value (NaN and
    -0.0 included)."""
    return len(a) == len(b) and all(json.dumps(x, sort_keys=True) == json.dumps(y, sort_keys=True)
                                    for x, y in zip(a, b))
