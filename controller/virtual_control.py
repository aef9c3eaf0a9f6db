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
    a = np.array([u1[0], u1[1], u1[2] + gravity], dtype=float)
    saturated = False
    a_min = 0.05 * gravity  # never ask for a downward or vanishing thrust vector
    if a[2] < a_min:
        a[2] = a_min
        saturated = True
    horiz = math.hypot(a[0], a[1])
    if horiz > a[2] * math.tan(tilt_max):
        a[:2] *= a[2] * math.tan(tilt_max) / horiz
        saturated = True
    norm = float(np.linalg.norm(a))
    if mass * norm > thrust_max:
        a *= thrust_max / (mass * norm)
        norm = thrust_max / mass
        saturated = True
    c, s = math.cos(yaw), math.sin(yaw)
    pitch = math.atan((a[0] * c + a[1] * s) / a[2])
    roll = math.asin(max(-1.0, min(1.0, (a[0] * s - a[1] * c) / norm)))
    return VirtualCommand(mass * norm, roll, pitch, a - np.array([0.0, 0.0, gravity]), saturated)
