"""Estimates of the external disturbances d_ζ, d_ϑ from telemetry, for compensation.

Each tick, the lumped disturbance of a game averaged over the last control period comes from the
measured increment of ξ (:func:`controller.learning.irl.lumped_disturbance`, nominal model). Removing the
parts the controller knows — the reference terms and, for the position game, the attitude-coupling
term f_ϑ(F) = (F/m)(R(ϑ) - R_r) b_z — leaves the external disturbance, which a first-order low-pass
smooths. Units: d_ζ/m [m/s²] (position game's input units), d_ϑ [N m].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.frames import euler_to_rotation
from controller.games import Game
from controller.learning.irl import lumped_disturbance


@dataclass
class DisturbanceObserver:
    """External disturbance of one game, in its input units, low-passed with time constant ``tau`` [s]."""

    game: Game
    tau: float = 0.1
    estimate: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lumped: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _prev: tuple | None = None  # (t, ξ, u) of the previous tick

    def update(self, t: float, xi: np.ndarray, u: np.ndarray, known: np.ndarray | None = None) -> np.ndarray:
        """Tick at t with ξ(t) and the input u applied from t on.

        ``known`` (3,): the mean, over the period that just ended, of the part of the lumped
        disturbance the controller accounts for itself (reference terms, coupling); it is removed.
        """
        if self._prev is not None:
            t0, xi0, u0 = self._prev
            v = lumped_disturbance(np.array([t0, t]), np.array([xi0, xi]), u0[None], self.game)[0]
            self.lumped = v
            d = v - (known if known is not None else 0.0)
            a = min(1.0, (t - t0) / self.tau) if self.tau > 0 else 1.0
            self.estimate = self.estimate + a * (d - self.estimate)
        self._prev = (t, np.array(xi, float), np.array(u, float))
        return self.estimate


def coupling_term(thrust: float, mass: float, euler: np.ndarray, euler_ref: np.ndarray) -> np.ndarray:
    """f_ϑ(F) = (F/m)(R(ϑ) - R(ϑ_r)) b_z [m/s²]: what the attitude error does to the position game."""
    return thrust / mass * (euler_to_rotation(euler)[:, 2] - euler_to_rotation(euler_ref)[:, 2])
