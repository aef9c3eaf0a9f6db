"""The virtual position controller (SPEC §4): u₁ -> collective thrust F and attitude reference.

    u₁ = -g b_z + (F/m) R(ϕ_r, θ_r, ψ_r) b_z
    F   = m ‖u₁ + g b_z‖,   θ_r = atan((u_x cψ_r + u_y sψ_r) / (u_z + g)),
    ϕ_r = asin((u_x sψ_r - u_y cψ_r) / ‖u₁ + g b_z‖)

ENU world, ZYX Euler, SI units. Limits (tilt, thrust) are applied and the u₁ that the limited
(F, ϕ_r, θ_r) really produce is returned, so the learner sees what was applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VirtualCommand:
    """Thrust F [N], roll/pitch reference [rad] for heading ψ_r, and the u₁ they produce [m/s²]."""

    thrust: float
    roll: float
    pitch: float
    u1_applied: np.ndarray
    saturated: bool


def solve_virtual_control(
    u1: np.ndarray, yaw: float, mass: float, gravity: float, thrust_max: float = math.inf, tilt_max: float = 1.2
) -> VirtualCommand:
    """(F, ϕ_r, θ_r) from u₁ [m/s², ENU] and ψ_r [rad]; tilt ≤ tilt_max [rad], 0 < F ≤ thrust_max [N]."""
    # in floats, each step as numpy did it on the vector a = u₁ + g b_z (the same bits; ‖a‖ by numpy's own dot)
    ax, ay, az = float(u1[0]), float(u1[1]), float(u1[2] + gravity)
    saturated = False
    a_min = 0.05 * gravity  # never ask for a downward or vanishing thrust vector
    if az < a_min:
        az = a_min
        saturated = True
    horiz = math.hypot(ax, ay)
    if horiz > az * math.tan(tilt_max):
        k = az * math.tan(tilt_max) / horiz
        ax, ay = ax * k, ay * k
        saturated = True
    a = np.array([ax, ay, az])
    norm = math.sqrt(a.dot(a))  # (np.linalg.norm's arithmetic without its checks)
    if mass * norm > thrust_max:
        k = thrust_max / (mass * norm)
        ax, ay, az = ax * k, ay * k, az * k
        norm = thrust_max / mass
        saturated = True
    c, s = math.cos(yaw), math.sin(yaw)
    pitch = math.atan((ax * c + ay * s) / az)
    roll = math.asin(max(-1.0, min(1.0, (ax * s - ay * c) / norm)))
    return VirtualCommand(mass * norm, roll, pitch, np.array([ax, ay, az - gravity]), saturated)
