"""External disturbances d_ζ (force, ENU world) and d_ϑ (torque) as functions of scenario time.

A disturbance is anything with ``sample(t) -> (len(t), 6)`` giving ``[d_ζ (N, ENU), d_ϑ (N m)]`` at
scenario times ``t`` [s]. The paper plant takes d_ϑ in Euler coordinates, the rigid body in FLU body
axes (SPEC §2). Scenario time starts when the vehicle is first armed in OFFBOARD; before that (t < 0)
every disturbance here is zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from controller.time_table import read_time_table


class Disturbance(Protocol):
    """Template: ``sample(t)`` with t of shape (k,) [s] returns (k, 6) [N, N m]. One may also have
    ``off_between(lo, hi)``: True where d = 0 over all of [lo, hi] [s] (the plant then samples nothing)."""

    def sample(self, t: np.ndarray) -> np.ndarray: ...


class DisturbanceFileError(ValueError):
    """A disturbance profile file that cannot be used; the message says where and why."""


@dataclass(frozen=True)
class NoDisturbance:
    """d = 0."""

    def off_between(self, lo: float, hi: float) -> bool:
        """Always: d = 0."""
        return True

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.zeros((len(t), 6))


def paper_windows(t_sim: float = 150.0) -> tuple[tuple[float, float], ...]:
    """Γ = [T/8, T/6] ∪ [T/4, T/3] ∪ [T/2, 3T/5] ∪ [5T/6, 7T/8] (SPEC §3)."""
    T = t_sim
    return ((T / 8, T / 6), (T / 4, T / 3), (T / 2, 3 * T / 5), (5 * T / 6, 7 * T / 8))


@dataclass(frozen=True)
class PaperDisturbance:
    """SPEC §3: d_ζ = d_ϑ = a(t) = [0.2 sin(0.1 t), 0.2 cos(0.1 t), 0.1] for t in Γ, else 0; times
    ``amplitude`` (dimensionless, 1: the paper's; a campaign's disturbance_scale)."""

    t_sim: float = 150.0
    windows: tuple[tuple[float, float], ...] = field(default=())
    amplitude: float = 1.0

    def __post_init__(self) -> None:
        if not self.windows:
            object.__setattr__(self, "windows", paper_windows(self.t_sim))

    def active(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        on = np.zeros(t.shape, dtype=bool)
        for a, b in self.windows:
            on |= (t >= a) & (t <= b)
        return on

    def off_between(self, lo: float, hi: float) -> bool:
        """Whether d = 0 at every instant of [lo, hi] [s] (most control periods)."""
        return not any(a <= hi and lo <= b for a, b in self.windows)

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.off_between(float(t.min()), float(t.max())):  # most control periods: all off
            return np.zeros((len(t), 6))
        on = self.active(t)
        a = np.stack([0.2 * np.sin(0.1 * t), 0.2 * np.cos(0.1 * t), np.full(t.shape, 0.1)], axis=-1)
        a *= on[:, None] * self.amplitude  # (x 1.0 is exact: the paper's a(t) to the last bit)
        return np.concatenate([a, a], axis=1)


@dataclass(frozen=True)
class ProfileDisturbance:
    """A tabulated profile, linearly interpolated, zero outside its time span.

    CSV columns (header line required, any order): ``t`` [s] and any of ``fx fy fz`` [N, ENU],
    ``mx my mz`` [N m], ``wx wy wz`` [m/s, ENU wind]. Wind acts through the linear drag, so it adds the
    force K_ζ w (K_ζ from the vehicle file, given as ``drag``).
    """

    t: np.ndarray
    values: np.ndarray  # (k, 6)
    source: str = "<array>"

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.empty((len(t), 6))
        for j in range(6):
            out[:, j] = np.interp(t, self.t, self.values[:, j], left=0.0, right=0.0)
        return out

    @classmethod
    def from_csv(cls, path: str | Path, drag: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> "ProfileDisturbance":
        """Read a profile CSV (see the class); every problem is a :class:`DisturbanceFileError`
        that names the file, the line and the column."""
        names = ("fx", "fy", "fz", "mx", "my", "mz")
        wind = ("wx", "wy", "wz")
        columns = ("t", *names, *wind)
        header, rows = read_time_table(
            path, "disturbance file", f"a 't' column and any of {', '.join(columns[1:])}, each once",
            lambda h: "t" in h and set(h) <= set(columns) and len(set(h)) == len(h), DisturbanceFileError, blank=0.0)
        col = {name: rows[:, j] for j, name in enumerate(header)}
        zero = np.zeros(len(rows))
        table = np.zeros((len(rows), 7))
        table[:, 0] = col["t"]
        for j, name in enumerate(names):
            table[:, 1 + j] = col.get(name, zero)
        for j, name in enumerate(wind):
            table[:, 1 + j] += drag[j] * col.get(name, zero)
        return cls(t=table[:, 0].copy(), values=table[:, 1:].copy(), source=str(path))


def describe(d: Disturbance) -> str:
    """One line for logs and STATUSTEXT."""
    if isinstance(d, PaperDisturbance):
        scale = "" if d.amplitude == 1.0 else f"{d.amplitude:g} x "
        return scale + "paper a(t) in " + ", ".join(f"[{a:g},{b:g}]" for a, b in d.windows) + " s"
    if isinstance(d, ProfileDisturbance):
        return f"profile {d.source} ({d.t[0]:g}..{d.t[-1]:g} s)"
    return "none" if isinstance(d, NoDisturbance) else type(d).__name__


