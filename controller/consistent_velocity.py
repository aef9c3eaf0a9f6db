"""A velocity consistent with the position it comes with: a second-order complementary filter.

The position game's state is (p − p_r, v − v_r), and its dynamics assume ṗ = v. An autopilot's
estimator does not promise that: PX4's EKF2 corrects its output position and velocity towards its
delayed states separately (EKF2_TAU_POS, EKF2_TAU_VEL), so the velocity it sends can differ from the
rate of change of the position it sends by tenths of a metre per second for seconds at a time
(measured on PX4 SITL, SIH quadrotor: 0.24–0.32 m RMS over 1-s windows). A controller that holds
the velocity error at zero then drifts in position, and the learner's data break the game's model.

The filter keeps the estimator's velocity at high frequency (no lag) and replaces its slow part by
the position's rate of change: with q a copy of the position integrated from v + b,

    q̇ = v + b + 2ζω (p − q),    ḃ = ω² (p − q),    output v + b,

so b is the estimator's velocity error as seen from its own position, below about ω [rad/s]. Where
the two agree (our SITL without sensor errors) b stays at zero. Frames: any, as long as p and v are
in the same one; units SI.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ConsistentVelocity:
    """Running filter; feed it every sample, in time order."""

    omega: float = 2.0  # [rad/s] the bandwidth below which the position's rate of change wins
    zeta: float = 1.0  # damping
    q: np.ndarray | None = None  # [m] the position integrated from the output velocity
    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m/s] added to the estimator's velocity
    _last: tuple[float, np.ndarray] | None = None  # (t [s], v [m/s]) of the previous sample

    def __post_init__(self) -> None:
        if not (self.omega > 0 and self.zeta > 0):
            raise ValueError(f"ConsistentVelocity needs omega > 0 and zeta > 0, got {self.omega}, {self.zeta}")

    def update(self, t: float, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The velocity [m/s] to fly on at time t [s], from the estimator's position [m] and velocity [m/s]."""
        p, v = np.asarray(position, float), np.asarray(velocity, float)
        if self._last is None or self.q is None:
            self.q = p.copy()
        else:
            t0, v0 = self._last
            dt = t - t0
            if dt <= 0:
                raise ValueError(f"ConsistentVelocity samples must move forward in time (t {t0} then {t})")
            self.q = self.q + (0.5 * (v0 + v) + self.bias) * dt  # predict: the velocity's trapezoid over the period
            e = p - self.q
            self.q = self.q + min(1.0, 2 * self.zeta * self.omega * dt) * e
            self.bias = self.bias + self.omega ** 2 * dt * e
        self._last = (float(t), v)
        return v + self.bias
