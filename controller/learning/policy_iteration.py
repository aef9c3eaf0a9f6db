"""Off-policy policy iteration over a data set of integration windows (SPEC §6).

Each iteration j rebuilds the Bellman rows for the current target policies (W_aʲ, W_dʲ) from the
windows' moments (the data are off-policy, so the same windows serve every iteration), solves them
with a :class:`controller.learning.solvers.Solver` (R3F2 warm-started at the previous iteration's weights by
default), and stops when the weights stop moving.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from controller.games import Game
from controller.learning.bases import critic_weights_to_P
from controller.learning.irl import Bases, WindowMoments, bellman_rows, pack_weights, unpack_weights
from controller.learning.solvers import Solver


@dataclass
class Iteration:
    """One policy-iteration step: the new weights and how well they fit."""

    j: int
    Wc: np.ndarray
    Wa: np.ndarray
    Wd: np.ndarray
    step: float  # ‖W^j - W^{j-1}‖ / ‖W^j‖
    residual: float  # RMS of C - ΞW over the windows, relative to RMS of C
    windows: int
    extra: dict | None = None  # further unknowns of the regression (model-free: N, b), arrays

    @property
    def K(self) -> np.ndarray:
        """Gain of the learned actor, u = -K ξ (for a linear actor basis)."""
        return -self.Wa.T

    @property
    def L(self) -> np.ndarray:
        """Gain of the learned disturbance player, v = L ξ."""
        return self.Wd.T

    def P(self, bases: Bases) -> np.ndarray:
        return critic_weights_to_P(bases.critic, self.Wc)

    def as_dict(self, bases: Bases) -> dict:
        return {
            "iteration": self.j,
            "P": self.P(bases).tolist(),
            "K": self.K.tolist(),
            "L": self.L.tolist(),
            "Wc": self.Wc.tolist(),
            "step": self.step,
            "residual": self.residual,
            "windows": self.windows,
            **({k: np.asarray(v).tolist() for k, v in self.extra.items()} if self.extra else {}),
        }


@dataclass
class PIResult:
    """The iteration history and whether it converged; ``final`` is the last iteration."""

    history: list[Iteration] = field(default_factory=list)
    converged: bool = False
    seconds: float = 0.0

    @property
    def final(self) -> Iteration:
        return self.history[-1]


def relative_residual(Xi: np.ndarray, C: np.ndarray, w: np.ndarray) -> float:
    """RMS(C - Ξw) / RMS(C): 0 for a perfect fit (the exact solution fits exactly on exact data)."""
    r = C - Xi @ w
    return float(np.sqrt(np.mean(r * r)) / max(np.sqrt(np.mean(C * C)), 1e-300))


def policy_iteration(
    moments: WindowMoments,
    game: Game,
    bases: Bases,
    solver_factory: Callable[[], Solver],
    K0: np.ndarray,
    L0: np.ndarray | None = None,
    max_iterations: int = 10,
    tol: float = 1e-3,
    warm_start: bool = True,
    w_start: np.ndarray | None = None,
) -> PIResult:
    """Iterate from the target policies u = -K0 ξ, v = L0 ξ (linear actor/disturbance bases).

    ``tol``: stop when ‖W^j - W^{j-1}‖ ≤ tol ‖W^j‖. ``warm_start``: each iteration's solver starts at
    the previous iteration's weights (for R3F2 that is its prior Ŵ₀). ``w_start``: the first prior.
    """
    t_start = time.perf_counter()
    m = game.m
    if bases.actor.degrees != (1,) or bases.disturbance.degrees != (1,):
        raise ValueError("policy_iteration starts from linear gains; use linear actor/disturbance bases")
    Wa = -np.asarray(K0, dtype=float).T
    Wd = np.zeros_like(Wa) if L0 is None else np.asarray(L0, dtype=float).T
    n_w = bases.n_weights(m)
    w_prev = np.zeros(n_w) if w_start is None else np.asarray(w_start, dtype=float)
    result = PIResult()
    for j in range(1, max_iterations + 1):
        Xi, C = bellman_rows(moments, Wa, Wd, game)
        solver = solver_factory()
        solver.reset(n_w, w_prev if (warm_start and (j > 1 or w_start is not None)) else None)
        solver.fit(Xi, C)
        w = solver.weights
        Wc, Wa, Wd = unpack_weights(w, bases, m)
        step = float(np.linalg.norm(w - w_prev) / max(np.linalg.norm(w), 1e-300))
        result.history.append(
            Iteration(j, Wc.copy(), Wa.copy(), Wd.copy(), step, relative_residual(Xi, C, w), len(moments))
        )
        w_prev = w
        if not np.all(np.isfinite(w)):
            break
        if j > 1 and step <= tol:
            result.converged = True
            break
    result.seconds = time.perf_counter() - t_start
    return result


def exact_weights(P: np.ndarray, K: np.ndarray, L: np.ndarray, bases: Bases) -> np.ndarray:
    """The weight vector of the exact solution (for residual checks against SPEC §5)."""
    from controller.learning.bases import P_to_critic_weights

    return pack_weights(P_to_critic_weights(bases.critic, P), -K.T, L.T)
