"""External disturbances d_ζ (force, ENU world) and d_ϑ (torque) as functions of scenario time.

A disturbance is anything with ``sample(t) -> (len(t), 6)`` giving ``[d_ζ (N, ENU), d_ϑ (N m)]`` at
scenario times ``t`` [s]. The paper plant takes d_ϑ in Euler coordinates, the rigid body in FLU body
axes (SPEC §2). Scenario time starts when the vehicle is first armed in OFFBOARD; before that (t < 0)
every disturbance here is zero.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np


class Disturbance(Protocol):
    """Template: ``sample(t)`` with t of shape (k,) [s] returns (k, 6) [N, N m]."""

    def sample(self, t: np.ndarray) -> np.ndarray: ...


class DisturbanceFileError(ValueError):
    """A disturbance profile file that cannot be used; the message says where and why."""


@dataclass(frozen=True)
class NoDisturbance:
    """d = 0."""

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.zeros((len(t), 6))


def paper_windows(t_sim: float = 150.0) -> tuple[tuple[float, float], ...]:
    """Γ = [T/8, T/6] ∪ [T/4, T/3] ∪ [T/2, 3T/5] ∪ [5T/6, 7T/8] (SPEC §3)."""
    T = t_sim
    return ((T / 8, T / 6), (T / 4, T / 3), (T / 2, 3 * T / 5), (5 * T / 6, 7 * T / 8))


@dataclass(frozen=True)
class PaperDisturbance:
    """SPEC §3: d_ζ = d_ϑ = a(t) = [0.2 sin(0.1 t), 0.2 cos(0.1 t), 0.1] for t in Γ, else 0."""

    t_sim: float = 150.0
    windows: tuple[tuple[float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.windows:
            object.__setattr__(self, "windows", paper_windows(self.t_sim))

    def active(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        on = np.zeros(t.shape, dtype=bool)
        for a, b in self.windows:
            on |= (t >= a) & (t <= b)
        return on

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        lo, hi = float(t.min()), float(t.max())
        if not any(a <= hi and lo <= b for a, b in self.windows):  # most control periods: all off
            return np.zeros((len(t), 6))
        on = self.active(t)
        a = np.stack([0.2 * np.sin(0.1 * t), 0.2 * np.cos(0.1 * t), np.full(t.shape, 0.1)], axis=-1)
        a *= on[:, None]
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
        where = f"disturbance file {path}"
        try:
            text = Path(path).read_bytes().decode("utf-8")
        except OSError as exc:
            raise DisturbanceFileError(f"cannot read disturbance file {path}: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise DisturbanceFileError(f"{where} is not a text CSV file (header t,fx,...)") from None
        lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
        if not lines:
            raise DisturbanceFileError(f"{where} is empty; it needs a header (t and any of {', '.join(columns[1:])}) "
                                       "and at least two rows")
        cells = list(csv.reader(ln for _, ln in lines))
        header = [h.strip() for h in cells[0]]
        unknown = [h for h in header if h not in columns]
        if "t" not in header or unknown or len(set(header)) != len(header):
            raise DisturbanceFileError(
                f"{where} line {lines[0][0]}: the header needs a 't' column and only {', '.join(columns[1:])}, "
                f"each once; got {header}"
            )
        if len(lines) < 3:
            raise DisturbanceFileError(f"{where} needs at least two rows of values, got {len(lines) - 1}")
        table = np.zeros((len(lines) - 1, 7))
        for i, ((lineno, _), row) in enumerate(zip(lines[1:], cells[1:])):
            at = f"{where} line {lineno}"
            if len(row) != len(header):
                raise DisturbanceFileError(f"{at}: {len(row)} values, expected {len(header)} ({','.join(header)})")
            values = {}
            for h, v in zip(header, row):
                if not v.strip() and h != "t":
                    continue  # an empty cell is 0
                try:
                    values[h] = float(v)
                except ValueError:
                    raise DisturbanceFileError(f"{at}: column {h} is {v.strip()!r}, not a number") from None
                if not np.isfinite(values[h]):
                    raise DisturbanceFileError(f"{at}: column {h} is {v.strip()}; every value must be finite")
            table[i, 0] = values["t"]
            for j, name in enumerate(names):
                table[i, 1 + j] = values.get(name, 0.0)
            for j, name in enumerate(wind):
                table[i, 1 + j] += drag[j] * values.get(name, 0.0)
            if i and table[i, 0] <= table[i - 1, 0]:
                raise DisturbanceFileError(f"{at}: t = {table[i, 0]:g} after {table[i - 1, 0]:g}; "
                                           "column t must increase strictly")
        return cls(t=table[:, 0].copy(), values=table[:, 1:].copy(), source=str(path))


def describe(d: Disturbance) -> str:
    """One line for logs and STATUSTEXT."""
    if isinstance(d, PaperDisturbance):
        return "paper a(t) in " + ", ".join(f"[{a:g},{b:g}]" for a, b in d.windows) + " s"
    if isinstance(d, ProfileDisturbance):
        return f"profile {d.source} ({d.t[0]:g}..{d.t[-1]:g} s)"
    return "none" if isinstance(d, NoDisturbance) else type(d).__name__


