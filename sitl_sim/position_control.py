"""The vehicle's own PX4-style position controller (hold and land), used in HOLD, LAND, the level
descent of POSCTL and ALTCTL without sticks, and the failsafes.

P on position -> PI on velocity -> acceleration -> thrust vector -> attitude setpoint + thrust,
closed by the 1-kHz rate loop of the kernels. ENU world, SI units, radians. It flies on the SITL's
truth, as PX4 flies on its estimator.
"""

from __future__ import annotations

import math

import numpy as np

from controller import frames
from sitl_sim.plant import ActuatorCommand, ActuatorMode, VehicleState
from sitl_sim.vehicle import VehicleParams


def attitude_from_thrust(thrust_vec: np.ndarray, yaw: float) -> np.ndarray:
    """Quaternion (FLU->ENU) whose body z is along ``thrust_vec`` with heading ``yaw`` [rad]."""
    z_b = thrust_vec / np.linalg.norm(thrust_vec)
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y_b = np.cross(z_b, x_c)
    n = np.linalg.norm(y_b)
    y_b = y_b / n if n > 1e-6 else np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    x_b = np.cross(y_b, z_b)
    return frames.rotation_to_quaternion(np.column_stack([x_b, y_b, z_b]))


class PositionController:
    """Hold a position (or descend at a set speed) with the vehicle's gains; keeps its integrator."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        g = vehicle.autopilot
        self.kp = np.array(g.position_p)
        self.kv = np.array(g.velocity_p)
        self.ki = np.array(g.velocity_i)
        self.vmax = np.array(g.velocity_max)
        self.integ = np.zeros(3)

    def reset(self) -> None:
        self.integ[:] = 0.0

    def command(
        self, state: VehicleState, target: np.ndarray, yaw: float, dt: float, descend_speed: float | None = None,
        level: bool = False,
    ) -> ActuatorCommand:
        """Attitude + thrust command towards ``target`` [m, ENU]; ``descend_speed`` [m/s] overrides z;
        ``level``: the horizontal left alone, the attitude level (PX4's Descend task)."""
        v_sp = np.clip(self.kp * (target - state.position), -self.vmax, self.vmax)
        if descend_speed is not None:
            v_sp[2] = -descend_speed
        err = v_sp - state.velocity
        if level:
            err[:2] = 0.0
            self.integ[:2] = 0.0
        if state.on_ground:
            self.integ[:] = 0.0
        else:
            self.integ = np.clip(self.integ + self.ki * err * dt, -3.0, 3.0)
        acc = self.kv * err + self.integ
        b = self.vehicle.body
        thrust_vec = b.mass * (acc + np.array([0.0, 0.0, b.gravity]))
        thrust_vec[2] = max(thrust_vec[2], 0.1 * b.mass * b.gravity)
        # tilt limit: keep the vertical component, shorten the horizontal one
        horiz = np.linalg.norm(thrust_vec[:2])
        max_h = thrust_vec[2] * math.tan(self.vehicle.autopilot.tilt_max)
        if horiz > max_h:
            thrust_vec[:2] *= max_h / horiz
        thrust = float(min(np.linalg.norm(thrust_vec), self.vehicle.thrust_max))
        return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=thrust, attitude=attitude_from_thrust(thrust_vec, yaw))
