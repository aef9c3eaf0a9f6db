"""One in-process flight of one controller on a perturbed plant, and its row of results.

The flight ``uav-compare`` flies for each of its rows and ``uav-campaign`` for each of its flights:
the plant is the nominal vehicle file with its mass, inertia and rotational drag scaled (the
controller keeps believing the nominal file), flown with :func:`tools.harness.fly`; the learners'
P and K are compared with the GARE of the plant flown (:func:`tools.ground_truth.flown_games`,
evaluation only) and with the nominal model's.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

MF = "/mf"  # suffix of a learning controller's name with the model-free learner (the default)
PAPER = "/paper"  # suffix of a learning controller's name with the paper's nominal-estimate learner
GAMES = ("position", "attitude")
LEARNING = ("r3f2-irl", "gd-rl", "ls-irl", "r3f2-irl-ff")  # the controllers that learn (NAME/mf, NAME/paper)


def canonical(name: str) -> str:
    """A controller's name as flights are known by: a learning controller's bare name is ``NAME/mf`` (the
    model-free learner is the default), so its flights keep the ids of the campaigns flown as ``NAME/mf``."""
    return name + MF if name in LEARNING else name


def known(name: str, controllers: tuple[str, ...]) -> bool:
    """Whether ``name`` is one of ``controllers``, or a learning one with a learner's suffix."""
    base = learner_of(name)[0]
    return name in controllers or base in LEARNING and name in (base + MF, base + PAPER)


def learner_of(name: str) -> tuple[str, str]:
    """(the controller, its learner's ``v_estimate``) of a name: ``NAME`` and ``NAME/mf`` model-free,
    ``NAME/paper`` the paper's nominal estimate."""
    if name.endswith(PAPER):
        return name.removesuffix(PAPER), "nominal"
    return name.removesuffix(MF), "model-free"


@dataclass(frozen=True)
class FlightCase:
    """What a flight is: a pure function of these fields (lockstep, seeded).

    ``controller``: a name of :data:`controller.factory.CONTROLLERS`, a learning one ``NAME/mf`` (the model-free
    learner) or ``NAME/paper`` (the paper's nominal estimate; see :func:`canonical`);
    ``duration`` [s] simulated; ``seed``: exploration and sensor noise; ``mass_scale``,
    ``inertia_scale``, ``drag_rot_scale``: the plant's body mass, inertia and rotational drag over the
    nominal file's (dimensionless), ``inertia_scale_x`` … ``drag_rot_scale_z`` each FLU axis' on top; ``model``: plant ``paper`` or ``rigid``; ``scenario``: ``paper`` or
    ``calm`` (no disturbance windows); ``disturbance_scale``: the paper scenario's a(t) times this
    (dimensionless); ``sensors``: a preset or sensor file; ``vehicle_file``: the nominal
    vehicle file (None: the paper's)."""

    controller: str
    duration: float
    seed: int = 0
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    drag_rot_scale: float = 1.0
    inertia_scale_x: float = 1.0
    inertia_scale_y: float = 1.0
    inertia_scale_z: float = 1.0
    drag_rot_scale_x: float = 1.0
    drag_rot_scale_y: float = 1.0
    drag_rot_scale_z: float = 1.0
    model: str = "paper"
    scenario: str = "paper"
    sensors: str = "none"
    disturbance_scale: float = 1.0
    vehicle_file: str | None = None


@dataclass
class FlownCase:
    """A flown case: ``row`` is uav-compare's row (metrics, learner outcomes, P/K errors); the
    controller and the log are there for what a caller adds to it."""

    case: FlightCase
    row: dict
    controller: object
    log: object = field(repr=False)


def build(name: str, vehicle, nominal, seed: int):  # noqa: ANN001, ANN201
    """The controller called ``name`` (see :func:`learner_of`) for this plant, believing the ``nominal``
    vehicle file."""
    from controller.factory import make_controller
    from controller.games import NominalModel

    base, v_estimate = learner_of(name)
    return make_controller(base, NominalModel.from_vehicle(nominal), thrust_max=vehicle.thrust_max,
                           torque_max=tuple(vehicle.torque_max), seed=seed, v_estimate=v_estimate)


def value_ratio(P: np.ndarray | None, P_behaviour: np.ndarray | None) -> float | None:
    """tr P_K / tr P_Kb: the worst-case cost of the policy flown at the end over the behaviour policy's, on
    the flown plant's game (controller.gare.policy_value; < 1: better); inf if only the behaviour policy
    has a finite one, None if the behaviour policy has none (nothing to compare with)."""
    if P_behaviour is None:
        return None
    return float(np.trace(P) / np.trace(P_behaviour)) if P is not None else float("inf")


def fly_case(case: FlightCase) -> FlownCase:
    """Fly ``case`` in this process and return its row (see :class:`FlownCase`)."""
    from controller.gare import policy_value, relative_error, solve_gare
    from sitl_sim.sensors import load_sensors
    from sitl_sim.vehicle import load_vehicle
    from tools.ground_truth import flown_games
    from tools.harness import fly

    nominal = load_vehicle(case.vehicle_file)
    inertia = (case.inertia_scale_x, case.inertia_scale_y, case.inertia_scale_z)
    drag = (case.drag_rot_scale_x, case.drag_rot_scale_y, case.drag_rot_scale_z)
    body = dataclasses.replace(nominal.body, mass=nominal.body.mass * case.mass_scale,
                               inertia=tuple(j * case.inertia_scale * a for j, a in zip(nominal.body.inertia, inertia)),
                               drag_rotational=tuple(d * case.drag_rot_scale * a
                                                     for d, a in zip(nominal.body.drag_rotational, drag)))
    vehicle = dataclasses.replace(nominal, body=body)
    ctrl = build(case.controller, vehicle, nominal, case.seed)
    log = fly(ctrl, model=case.model, scenario=case.scenario, duration=case.duration, vehicle=vehicle,
              sensors=load_sensors(case.sensors), sensor_seed=case.seed, disturbance_scale=case.disturbance_scale)
    row = {"name": case.controller, **log.metrics.as_dict(), "mass_scale": case.mass_scale,
           "inertia_scale": case.inertia_scale, "sensors": case.sensors,
           "compute_per_tick_us": 1e6 * log.controller_s / len(log.t), "wall_s": log.wall_s}
    learners = getattr(ctrl, "learners", ())
    truth = flown_games(vehicle, nominal)  # in process both ends of the normalisation use the plant's maxima
    for i, (game, lr) in enumerate(zip(GAMES, learners)):
        sol, nom = solve_gare(truth[i]), solve_gare(ctrl.games[i])
        it = lr.history[-1] if lr.history else None
        switch = log.t[np.argmax(log.learned[:, i])] if log.learned[:, i].any() else None
        row[game] = {
            "status": lr.status.name.lower(),
            "iterations": len(lr.history),
            "P_error": relative_error(it.P(ctrl.bases), sol.P) if it else None,
            "K_error": relative_error(it.K, sol.K) if it else None,
            "P_error_vs_nominal": relative_error(it.P(ctrl.bases), nom.P) if it else None,
            "nominal_vs_flown_P": relative_error(nom.P, sol.P),
            "switched_at_s": float(switch) if switch is not None and lr.gain is not None else None,
            "value_vs_behaviour": value_ratio(policy_value(truth[i], ctrl.K[i]),
                                              policy_value(truth[i], ctrl.K_behaviour[i])),
        }
    return FlownCase(case, row, ctrl, log)
