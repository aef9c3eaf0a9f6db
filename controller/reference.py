"""Reference trajectories: position ζ_r(t) [m, ENU] with ζ̇_r, ζ̈_r, and heading ψ_r(t) [rad] with ψ̇_r, ψ̈_r.

Every trajectory is a small class with ``sample(t) -> ReferenceSample`` (analytic derivatives);
a new one is a new class. ``t`` is scenario time [s] (0 when the vehicle is armed in OFFBOARD).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from controller.time_table import read_time_table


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
    """Template: ``sample(t)`` at scenario time t [s], a function of t alone (the controller may sample
    a period ahead, and samples the nodes inside each period for its learners). A trajectory may also
    have ``nodes(times) -> NodeSamples``, the same numbers in one step (see :func:`at_nodes`)."""

    def sample(self, t: float) -> ReferenceSample: ...


class NodeSamples(NamedTuple):
    """A trajectory at a few instants (the learners' quadrature nodes inside a period): ``translation``
    (k, 3, 3) rows pos [m], vel [m/s], acc [m/s²] (ENU); ``yaw`` (k, 3): ψ [rad], ψ̇ [rad/s], ψ̈ [rad/s²]."""

    translation: np.ndarray
    yaw: np.ndarray


def at_nodes(trajectory: Trajectory, times: list[float]) -> NodeSamples:
    """``trajectory`` at each of ``times`` [s]: its own ``nodes(times)`` where it has one (the numbers of its
    ``sample``, computed in one step), else from ``sample`` at each."""
    own = getattr(trajectory, "nodes", None)
    if own is not None:
        return own(times)
    s = [trajectory.sample(t) for t in times]
    return NodeSamples(np.array([[r.pos, r.vel, r.acc] for r in s]), np.array([[r.yaw, r.yaw_rate, r.yaw_acc] for r in s]))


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

    def nodes(self, times: list[float]) -> NodeSamples:
        """:meth:`sample` at each of ``times`` [s] as :class:`NodeSamples` (the same arithmetic, in floats)."""
        a, b, tx, ty, h, w = self.a, self.b, self.tx, self.ty, self.height, self.yaw_freq
        translation, yaw = [], []
        for t in times:
            sx, cx = math.sin(t / tx), math.cos(t / tx)
            sy, cy = math.sin(t / ty), math.cos(t / ty)
            translation.append([[a * sx, b * sy, h], [a * cx / tx, b * cy / ty, 0.0],
                                [-a * sx / tx**2, -b * sy / ty**2, 0.0]])
            yaw.append([math.cos(w * t), -w * math.sin(w * t), -w * w * math.cos(w * t)])
        return NodeSamples(np.array(translation, dtype=float), np.array(yaw, dtype=float))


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




@dataclass(frozen=True)
class Step:
    """Hover at ``start``, then step to ``end`` at time ``at`` [s] (a step response test)."""

    start: tuple[float, float, float] = (0.0, 0.0, 2.0)
    end: tuple[float, float, float] = (2.0, 1.0, 3.0)
    at: float = 5.0
    yaw: float = 0.0

    def sample(self, t: float) -> ReferenceSample:
        z = np.zeros(3)
        p = self.end if t >= self.at else self.start
        return ReferenceSample(np.array(p, dtype=float), z, z.copy(), self.yaw, 0.0, 0.0)


class ReferenceFileError(ValueError):
    """A trajectory file that cannot be used; the message says where and why."""


class Waypoints:
    """A trajectory from a CSV file ``t,x,y,z[,yaw]`` (s, m ENU, rad): a C² cubic spline through the
    points (velocity and acceleration from its derivatives), held at the last point afterwards."""

    def __init__(self, path: str) -> None:
        from scipy.interpolate import CubicSpline

        data = self.read_csv(path)
        self.t_end = float(data[-1, 0])
        self._pos = CubicSpline(data[:, 0], data[:, 1:4], bc_type="clamped")
        yaw = np.unwrap(data[:, 4]) if data.shape[1] == 5 else np.zeros(len(data))
        self._yaw = CubicSpline(data[:, 0], yaw, bc_type="clamped")
        self._t0 = float(data[0, 0])

    @staticmethod
    def read_csv(path: str) -> np.ndarray:
        """The rows of a waypoint file as an (n, 4 or 5) array; every problem is a
        :class:`ReferenceFileError` that names the file, the line and the column."""
        _, data = read_time_table(
            path, "trajectory file", "t,x,y,z or t,x,y,z,yaw",
            lambda h: h in (["t", "x", "y", "z"], ["t", "x", "y", "z", "yaw"]), ReferenceFileError)
        return data

    def sample(self, t: float) -> ReferenceSample:
        tt = min(max(t, self._t0), self.t_end)
        hold = t >= self.t_end or t <= self._t0
        z = np.zeros(3)
        return ReferenceSample(
            pos=np.asarray(self._pos(tt)),
            vel=z if hold else np.asarray(self._pos(tt, 1)),
            acc=z.copy() if hold else np.asarray(self._pos(tt, 2)),
            yaw=float(self._yaw(tt)),
            yaw_rate=0.0 if hold else float(self._yaw(tt, 1)),
            yaw_acc=0.0 if hold else float(self._yaw(tt, 2)),
        )


def make_trajectory(spec: str) -> Trajectory:
    """'paper' (the figure eight), 'hover', 'circle', 'step', or a CSV file path."""
    named = {"paper": FigureEight, "figure8": FigureEight, "hover": Hover, "circle": Circle, "step": Step}
    if spec in named:
        return named[spec]()
    if spec.endswith(".csv"):
        return Waypoints(spec)
    raise ValueError(f"unknown reference {spec!r}; use paper, hover, circle, step or a .csv file (t,x,y,z[,yaw])")
