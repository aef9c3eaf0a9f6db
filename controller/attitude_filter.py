"""The attitude-reference command filter: ϕ_r, θ_r from the position loop -> ϑ_r, ϑ̇_r, ϑ̈_r.

A critically damped second-order filter per axis, ẍ = ω²(c - x) - 2ω ẋ, with the command c held
over each control period and the filter propagated *exactly* (matrix exponential) between ticks.
The filter is the controller's own, so ϑ_r(t), ϑ̇_r(t) are known at every tick without numerical
differentiation; the attitude game's lumped disturbance v₂ = -K_ϑ ϑ̇_r - J ϑ̈_r + d_ϑ is then
measured through state increments (see :func:`controller.learning.irl.lumped_disturbance`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla


@dataclass
class CommandFilter:
    """Second-order command filter for ``dim`` channels: bandwidth ``omega`` [rad/s], period ``dt`` [s]."""

    omega: float = 20.0
    dt: float = 0.01
    dim: int = 2
    x: np.ndarray = field(default_factory=lambda: np.zeros(2))
    xdot: np.ndarray = field(default_factory=lambda: np.zeros(2))
    command: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        if not self.omega > 0 or not self.dt > 0:
            raise ValueError("command filter needs omega > 0 and dt > 0")
        w = self.omega
        A = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
        B = np.array([0.0, w * w])
        # exact discretisation of [x, xdot]' = A [x, xdot] + B c with c held over dt
        aug = np.block([[A, B[:, None]], [np.zeros((1, 3))]])
        M = sla.expm(aug * self.dt)
        self._Phi = M[:2, :2]
        self._Gam = M[:2, 2]
        self._aug = aug
        self._node_cache: dict[tuple[float, ...], list] = {}
        self._ahead: tuple | None = None  # (x, xdot, command, next x, next xdot): see prepare()
        self.x = np.zeros(self.dim)
        self.xdot = np.zeros(self.dim)
        self.command = np.zeros(self.dim)

    def reset(self, value: np.ndarray) -> None:
        """Start at rest at ``value`` (no initial transient)."""
        self.x = np.array(value, dtype=float)
        self.xdot = np.zeros(self.dim)
        self.command = np.array(value, dtype=float)

    def _step(self) -> tuple[np.ndarray, np.ndarray]:
        x = self._Phi[0, 0] * self.x + self._Phi[0, 1] * self.xdot + self._Gam[0] * self.command
        xd = self._Phi[1, 0] * self.x + self._Phi[1, 1] * self.xdot + self._Gam[1] * self.command
        return x, xd

    def prepare(self) -> None:
        """The next :meth:`advance` computed now, for the state as it is (x, ẋ and the command are replaced,
        never changed in place, so advance() takes it only if they are still the same arrays)."""
        self._ahead = (self.x, self.xdot, self.command, *self._step())

    def advance(self) -> None:
        """Propagate one period with the command held (call once per tick, before :meth:`set`)."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead[0] is self.x and ahead[1] is self.xdot and ahead[2] is self.command:
            self.x, self.xdot = ahead[3], ahead[4]
            return
        self.x, self.xdot = self._step()

    def set(self, command: np.ndarray) -> None:
        """The command held over the coming period."""
        self.command = np.array(command, dtype=float)

    @property
    def xddot(self) -> np.ndarray:
        """ẍ right after the command was set [per s²]."""
        w = self.omega
        return w * w * (self.command - self.x) - 2.0 * w * self.xdot

    def inside(self, offsets: np.ndarray) -> np.ndarray:
        """x, ẋ, ẍ at times ``offsets`` [s] after the current tick, with the current command held.

        Exact (matrix exponential); returns (len(offsets), 3, dim). Used by the learner to integrate
        the reference part of the attitude game's lumped disturbance inside each tick.
        """
        key = tuple(float(o) for o in offsets)
        maps = self._node_cache.get(key)
        if maps is None:  # each node's two rows of the map, as floats
            maps = [sla.expm(self._aug * o)[:2, :].tolist() for o in key]  # (G, 2, 3)
            self._node_cache[key] = maps
        # in floats, each element as the array form computes it: x = Φ₀₀ x + Φ₀₁ ẋ + Γ₀ c (left to right),
        # ẍ = ω² (c - x) - 2ω ẋ
        X, Xd, C = self.x.tolist(), self.xdot.tolist(), self.command.tolist()
        ww, w2 = self.omega * self.omega, 2.0 * self.omega
        out = []
        for (a0, a1, a2), (b0, b1, b2) in maps:
            x = [a0 * p + a1 * q + a2 * c for p, q, c in zip(X, Xd, C)]
            xd = [b0 * p + b1 * q + b2 * c for p, q, c in zip(X, Xd, C)]
            out.append([x, xd, [ww * (c - xk) - w2 * xdk for c, xk, xdk in zip(C, x, xd)]])
        return np.array(out)
