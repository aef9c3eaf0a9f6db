"""Controllers by name (the same names everywhere: uav-compare, uav-ctl, uav-fly).

``r3f2-irl`` (the paper's method), ``gd-rl``, ``ls-irl``, ``gare-hinf`` (exact model-based gains),
``pid`` (PX4-style cascade), and ``-ff`` variants (reference feedforward + disturbance compensation).
"""

from __future__ import annotations

import math
from dataclasses import replace

from controller.baselines import CascadedPID
from controller.games import NominalModel
from controller.gare import solve_gare
from controller.learning.learner import LearnerConfig
from controller.reference import FigureEight, Trajectory
from controller.tracking import ControllerConfig, GameTheoreticController, exploration_settings

CONTROLLERS = ("r3f2-irl", "gd-rl", "ls-irl", "gare-hinf", "pid", "r3f2-irl-ff", "gare-hinf-ff")
_SOLVER = {"r3f2-irl": "r3f2", "gd-rl": "gd", "ls-irl": "ls"}


def make_controller(
    name: str,
    model: NominalModel,
    trajectory: Trajectory | None = None,
    thrust_max: float = math.inf,
    torque_max: tuple[float, float, float] = (math.inf,) * 3,
    seed: int = 0,
    learn: bool = True,
    explore_scale: float = 1.0,
    gains: tuple | None = None,
    v_estimate: str = "nominal",
    learner: LearnerConfig | None = None,
):  # noqa: ANN201 - GameTheoreticController | CascadedPID
    """The controller called ``name`` (see :data:`CONTROLLERS`); ``gains`` (K₁, K₂) replace the
    behaviour gains (e.g. weights learned in an earlier flight); ``v_estimate`` picks the learner
    ("nominal": the lumped disturbance through the vehicle model, as the paper; "model-free");
    ``learner``: all learning settings instead (its solver is the one ``name`` says)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    trajectory = trajectory or FigureEight()
    if name == "pid":
        return CascadedPID(model, trajectory, thrust_max=thrust_max, torque_max=torque_max)
    ff = name.endswith("-ff")
    base = name.removesuffix("-ff")
    cfg = ControllerConfig(thrust_max=thrust_max, torque_max=tuple(torque_max), feedforward=ff, compensate=ff, seed=seed,
                           learner=learner if learner is not None else LearnerConfig(v_estimate=v_estimate))
    ep, ea, _, _ = exploration_settings(cfg)
    cfg = replace(cfg, explore_position=ep * explore_scale, explore_attitude=ea * explore_scale)
    if base == "gare-hinf":
        cfg = replace(cfg, learn=False)
        probe = GameTheoreticController(model, trajectory, cfg)
        return GameTheoreticController(model, trajectory, cfg, gains=tuple(solve_gare(g).K for g in probe.games))
    cfg = replace(cfg, learn=learn, learner=replace(cfg.learner, solver=_SOLVER[base]))
    return GameTheoreticController(model, trajectory, cfg, gains=gains)


def load_gains(path: str) -> tuple:
    """(K₁, K₂) from a JSON file in the per-game layout of uav-learn / uav-ctl --weights-out."""
    import json

    import numpy as np

    try:
        data = json.loads(open(path).read())
        gains = tuple(np.array(data[g]["K"], dtype=float) for g in ("position", "attitude"))
    except OSError as exc:
        raise ValueError(f"cannot read weights file {path}: {exc.strerror}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: expected {{'position': {{'K': 3x6}}, 'attitude': {{'K': 3x6}}}} ({exc})") from None
    for g, K in zip(("position", "attitude"), gains):
        if K.shape != (3, 6) or not np.all(np.isfinite(K)):
            raise ValueError(f"{path}: {g} K must be 3x6 finite numbers, got shape {K.shape}")
    return gains
