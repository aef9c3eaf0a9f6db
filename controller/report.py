"""The per-game JSON block shared by uav-learn, uav-ctl and uav-replay: learned P, K, L, their
history, and their distance from a GARE solution.

Which solution is the caller's to say: the game of the plant actually flown (``truth``, computed
for evaluation by :mod:`tools.ground_truth`, never by the controller) where the caller knows the
plant; otherwise the nominal model's game, reported as ``error_vs_nominal`` (a companion flying a
real vehicle knows no better, and says so).
"""

from __future__ import annotations

from controller.games import Game
from controller.gare import relative_error, solve_gare
from controller.learning.bases import P_to_critic_weights


def game_report(ctrl, i: int, truth: Game | None = None) -> dict:  # noqa: ANN001 - a GameTheoreticController
    """The per-game JSON block; ``truth``: the game of the plant flown, if the caller knows it."""
    lr = ctrl.learners[i]
    nominal = getattr(lr, "game", None) or (ctrl.games[i] if getattr(ctrl, "games", None) else None)
    ref = truth if truth is not None else nominal
    key = "error_vs_gare" if truth is not None else "error_vs_nominal"
    sol = solve_gare(ref) if ref is not None else None
    out: dict = {
        "status": lr.status.name.lower(),
        "status_text": lr.describe(),
        "v_estimate": lr.cfg.v_estimate,
        "iterations": len(lr.history),  # of the data held now
        "windows": lr.windows,
        "learning_s": lr.seconds,
        # every iteration, those on data a restart dropped first (as the log has them)
        "history": [it.as_dict(ctrl.bases) for it in getattr(lr, "discarded_history", []) + lr.history],
    }
    if sol is not None:
        out["gare" if truth is not None else "nominal_gare"] = {"P": sol.P.tolist(), "K": sol.K.tolist(), "L": sol.L.tolist()}
        if hasattr(lr, "residual_at") and lr.windows and getattr(lr, "game", None) is ref and ref is not None:
            out["residual_at_exact"] = lr.residual_at(P_to_critic_weights(ctrl.bases.critic, sol.P), -sol.K.T, sol.L.T)
        elif hasattr(lr, "residual_at_theta") and lr.windows and truth is not None:
            from controller.learning.model_free import exact_theta

            theta = exact_theta(sol.P, truth.G, truth.F, lr.layout)
            out["residual_at_exact"] = lr.residual_at_theta(theta, sol.K, sol.L)
    if hasattr(lr, "gated_windows"):
        out["windows_not_calm"] = lr.gated_windows
        out["windows_dropped"] = lr.dropped_windows
    if lr.history:
        it = lr.history[-1]
        out.update(P=it.P(ctrl.bases).tolist(), K=it.K.tolist(), L=it.L.tolist(),
                   validation=lr.validations[-1].__dict__ if lr.validations else None)
        if sol is not None:
            out[key] = {"P": relative_error(it.P(ctrl.bases), sol.P), "K": relative_error(it.K, sol.K),
                        "L": relative_error(it.L, sol.L)}
    return out
