"""Baselines a practitioner would fly instead of the learned games.

- :class:`CascadedPID`: PX4-style cascade — position P -> velocity PID (with the trajectory's velocity
  and acceleration as feedforward) -> acceleration -> thrust and attitude (the same virtual control
  as the games) -> attitude P -> Euler-rate PID -> torque. Gains chosen for this airframe (below).
- The model-based H∞ (GARE) controller is :class:`controller.tracking.GameTheoreticController` with
  ``learn=False`` and the exact gains of :func:`controller.gare.solve_gare`.

Both return the same :class:`controller.tracking.ControlOutput`, so every metric is computed alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller import frames
from controller.games import NominalModel
from controller.reference import Trajectory
from controller.tracking import ControlOutput, Telemetry
from controller.virtual_control import solve_virtual_control


@dataclass(frozen=True)
class PIDGains:
    """Cascade gains (PX4's structure; values for a 2.33-kg, J = 0.16 kg m² airframe)."""

    pos_p: tuple[float, float, float] = (0.95, 0.95, 1.0)  # [1/s]
    vel_p: tuple[float, float, float] = (1.8, 1.8, 4.0)  # [1/s]
    vel_i: tuple[float, float, float] = (0.4, 0.4, 2.0)  # [1/s²]
    vel_d: tuple[float, float, float] = (0.2, 0.2, 0.0)  # [-]
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # [1/s]
    rate_p: tuple[float, float, float] = (12.0, 12.0, 8.0)  # angular acceleration per rad/s [1/s]
    rate_i: tuple[float, float, float] = (4.0, 4.0, 2.0)  # [1/s²]
    rate_d: tuple[float, float, float] = (0.1, 0.1, 0.0)  # [-]
    rate_max: tuple[float, float, float] = (3.8, 3.8, 2.0)  # [rad/s]


class CascadedPID:
    """The practitioner's baseline; ``tick(telemetry)`` like the game controller."""

    def __init__(self, model: NominalModel, trajectory: Trajectory, gains: PIDGains | None = None, dt: float = 0.01,
                 thrust_max: float = math.inf, torque_max: tuple[float, float, float] = (math.inf,) * 3,
                 tilt_max: float = 1.2) -> None:
        self.model, self.trajectory, self.g, self.dt = model, trajectory, gains or PIDGains(), dt
        self.thrust_max, self.tilt_max = thrust_max, tilt_max
        self.torque_max = np.array(torque_max, dtype=float)
        self._vi = np.zeros(3)
        self._ri = np.zeros(3)
        self._prev_verr: np.ndarray | None = None
        self._prev_rerr: np.ndarray | None = None
        self.learned = (False, False)
        self.learners = ()

    def tick(self, tel: Telemetry) -> ControlOutput:
        g, dt, m = self.g, self.dt, self.model
        ref = self.trajectory.sample(tel.t)
        v_sp = np.array(g.pos_p) * (ref.pos - tel.position) + ref.vel
        verr = v_sp - tel.velocity
        self._vi = np.clip(self._vi + np.array(g.vel_i) * verr * dt, -3.0, 3.0)
        dverr = np.zeros(3) if self._prev_verr is None else (verr - self._prev_verr) / dt
        self._prev_verr = verr
        acc = np.array(g.vel_p) * verr + self._vi + np.array(g.vel_d) * dverr + ref.acc
        vc = solve_virtual_control(acc, ref.yaw, m.mass, m.gravity, self.thrust_max, self.tilt_max)
        att_sp = np.array([vc.roll, vc.pitch, ref.yaw])
        e_att = att_sp - tel.euler
        e_att[2] = frames.wrap_pi(e_att[2])
        rate_sp = np.clip(np.array(g.att_p) * e_att, -np.array(g.rate_max), np.array(g.rate_max))
        rate_sp[2] += ref.yaw_rate
        rates = tel.euler_rates
        rerr = rate_sp - rates
        self._ri = np.clip(self._ri + np.array(g.rate_i) * rerr * dt, -2.0, 2.0)
        drerr = np.zeros(3) if self._prev_rerr is None else (rerr - self._prev_rerr) / dt
        self._prev_rerr = rerr
        alpha = np.array(g.rate_p) * rerr + self._ri + np.array(g.rate_d) * drerr
        torque = np.clip(np.array(m.inertia) * alpha, -self.torque_max, self.torque_max)
        xi1 = np.concatenate([tel.position - ref.pos, tel.velocity - ref.vel])
        xi2 = np.concatenate([-e_att, rates - np.array([0.0, 0.0, ref.yaw_rate])])
        return ControlOutput(tel.t, vc.thrust, att_sp, torque, xi1, xi2, vc.u1_applied, torque, ref, (False, False))
