"""Reference trajectories: position ζ_r(t) [m, ENU] with ζ̇_r, ζ̈_r, and heading ψ_r(t) [rad] with ψ̇_r, ψ̈_r.

Every trajectory is a small class with ``sample(t) -> ReferenceSample`` (analytic derivatives);
a new one is a new class. ``t`` is scenario time [s] (0 when the vehicle is armed in OFFBOARD).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class ReferenceSample:
    """ζ_r, ζ̇_r, ζ̈_r (3,) [m, m/s, m/s², ENU] and ψ_r, ψ̇_r, ψ̈_r [rad, rad/s, rad/s²]."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float
    yaw_rate: float
    yaw_acc: float


class Trajectory(Protocol):
    """Template: ``sample(t)`` at scenario time t [s]."""

    def sample(self, t: float) -> ReferenceSample: ...


@dataclass(frozen=True)
class FigureEight:
    """SPEC §3: ζ_r = [a sin(t/Tx), b sin(t/Ty), h], ψ_r = cos(w t) (paper: 10, 10, 10, 20, 8, 0.5)."""

    a: float = 10.0
    b: float = 10.0
    tx: float = 10.0
    ty: float = 20.0
    height: float = 8.0
    yaw_freq: float = 0.5

    def sample(self, t: float) -> ReferenceSample:
        sx, cx = math.sin(t / self.tx), math.cos(t / self.tx)
        sy, cy = math.sin(t / self.ty), math.cos(t / self.ty)
        w = self.yaw_freq
        return ReferenceSample(
            pos=np.array([self.a * sx, self.b * sy, self.height]),
            vel=np.array([self.a * cx / self.tx, self.b * cy / self.ty, 0.0]),
            acc=np.array([-self.a * sx / self.tx**2, -self.b * sy / self.ty**2, 0.0]),
            yaw=math.cos(w * t),
            yaw_rate=-w * math.sin(w * t),
            yaw_acc=-w * w * math.cos(w * t),
        )


@dataclass(frozen=True)
class Hover:
    """Hold a point [m, ENU] with a fixed heading [rad]."""

    point: tuple[float, float, float] = (0.0, 0.0, 2.0)
    yaw: float = 0.0

    def sample(self, t: float) -> ReferenceSample:
        z = np.zeros(3)
        return ReferenceSample(np.array(self.point, dtype=float), z, z.copy(), self.yaw, 0.0, 0.0)


@dataclass(frozen=True)
class Circle:
    """A horizontal circle of ``radius`` [m] at ``height`` [m], ``period`` [s], facing along the path."""

    radius: float = 5.0
    height: float = 5.0
    period: float = 30.0

    def sample(self, t: float) -> ReferenceSample:
        w = 2 * math.pi / self.period
        c, s = math.cos(w * t), math.sin(w * t)
        r = self.radius
        return ReferenceSample(
            pos=np.array([r * c, r * s, self.height]),
            vel=np.array([-r * w * s, r * w * c, 0.0]),
            acc=np.array([-r * w * w * c, -r * w * w * s, 0.0]),
            yaw=math.atan2(c, -s),
            yaw_rate=w,
            yaw_acc=0.0,
        )


TRAJECTORIES = {"paper": FigureEight, "figure8": FigureEight, "hover": Hover, "circle": Circle}
