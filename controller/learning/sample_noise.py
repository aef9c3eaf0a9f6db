"""How noisy the measured samples are, from the samples themselves (no model, no sensor datasheet).

At 100 Hz the plant's own motion is smooth: the second difference of a measured signal,
Δ²x_k = x_{k+1} - 2x_k + x_{k-1}, is then almost all measurement noise, and for white noise of
covariance Σ, E[Δ²x Δ²xᵀ] = 6Σ. The input the behaviour policy applies feeds that noise back
(u = -K(ξ + n) + ...), so E[Δ²u Δ²xᵀ] = -6KΣ = 6 E[u_k n_kᵀ]: the input-noise covariance, again
without knowing K. Noise that is slow (an estimator's drift) is not seen here; the regression's
constant term and the calm-phase gate handle that. Pure computation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.frames import wrap_pi


@dataclass
class SampleNoise:
    """Running Δ² statistics of samples x (p,) and of the input u (m,) held from each sample on.

    ``add(x, u)`` once per regular tick (``wrap``: components of x that are angles); ``reset()`` after
    a gap. ``sigma`` (p, p) and ``c_un`` (m, p) are the estimates so far (zero before any).
    """

    p: int
    m: int
    wrap: tuple[int, ...] = ()
    count: int = 0
    _xx: np.ndarray = field(init=False)
    _ux: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self._xx = np.zeros((self.p, self.p))
        self._ux = np.zeros((self.m, self.p))
        self._x: list[np.ndarray] = []
        self._u: list[np.ndarray] = []

    def reset(self) -> None:
        """A gap in the samples: second differences never straddle it."""
        self._x.clear()
        self._u.clear()

    def add(self, x: np.ndarray, u: np.ndarray | None) -> None:
        """Sample x_k and the input u_{k-1} held over the interval that ended at it (None at a start)."""
        self._x.append(np.array(x, dtype=float))
        if u is not None:
            self._u.append(np.array(u, dtype=float))
        if len(self._x) > 4:
            self._x.pop(0)
        if len(self._u) > 3:
            self._u.pop(0)
        if len(self._x) == 4 and len(self._u) == 3:
            # x_{k-3}, x_{k-2}, x_{k-1} and u_{k-3}, u_{k-2}, u_{k-1} (u_j is held from sample j on):
            # both second differences are centred on sample k-2, whose noise u_{k-2} carries
            x0, x1, x2 = self._x[:3]
            d1, d2 = x1 - x0, x2 - x1
            for i in self.wrap:
                d1[i], d2[i] = wrap_pi(d1[i]), wrap_pi(d2[i])
            dx = d2 - d1
            u0, u1, u2 = self._u
            du = u2 - 2.0 * u1 + u0
            self._xx += np.outer(dx, dx)
            self._ux += np.outer(du, dx)
            self.count += 1

    @property
    def sigma(self) -> np.ndarray:
        return self._xx / (6.0 * self.count) if self.count else np.zeros((self.p, self.p))

    @property
    def c_un(self) -> np.ndarray:
        return self._ux / (6.0 * self.count) if self.count else np.zeros((self.m, self.p))
