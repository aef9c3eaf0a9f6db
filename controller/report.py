"""The per-game JSON block shared by uav-learn, uav-ctl and uav-replay: learned P, K, L, their
history, and their distance from the exact GARE solution."""

from __future__ import annotations

from controller.bases import P_to_critic_weights
from controller.gare import relative_error, solve_gare


def game_report(ctrl, i: int) -> dict:  # noqa: ANN001 - a GameTheoreticController
    """The per-game JSON block shared by uav-learn, uav-ctl and uav-replay."""
    lr = ctrl.learners[i]
    sol = solve_gare(lr.game)
    out: dict = {
        "status": lr.status.name.lower(),
        "status_text": lr.describe(),
        "iterations": len(lr.history),
        "windows": lr.windows,
        "learning_s": lr.seconds,
        "gare": {"P": sol.P.tolist(), "K": sol.K.tolist(), "L": sol.L.tolist()},
        "residual_at_exact": lr.residual_at(P_to_critic_weights(ctrl.bases.critic, sol.P), -sol.K.T, sol.L.T)
        if lr.windows else None,
        "history": [it.as_dict(ctrl.bases) for it in lr.history],
    }
    if lr.history:
        it = lr.history[-1]
        out.update(
            P=it.P(ctrl.bases).tolist(),
            K=it.K.tolist(),
            L=it.L.tolist(),
            error_vs_gare={"P": relative_error(it.P(ctrl.bases), sol.P), "K": relative_error(it.K, sol.K),
                           "L": relative_error(it.L, sol.L)},
            validation=lr.validations[-1].__dict__ if lr.validations else None,
        )
    return out
