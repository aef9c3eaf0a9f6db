"""In-flight watch over a learned gain: if the vehicle behaves worse under it than under the
behaviour policy, the behaviour gain comes back.

Validation (:func:`controller.learner.validate`) checks learned weights against the nominal model
and the data; this checks them against the plant, after the switch. The running cost
c = ξᵀQξ + uᵀRu of the game is averaged with time constant ``tau``; the learned gain is given up
when that average exceeds ``factor`` times the behaviour policy's mean cost over the flight before
the switch (exploration included), or when ξ or u is not finite. Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class MonitorConfig:
    """When a learned gain is given up (``factor`` ≤ 0 turns the watch off)."""

    factor: float = 10.0  # revert above this multiple of the behaviour policy's mean cost
    tau: float = 0.5  # [s] time constant of the running cost under the learned gain


@dataclass
class GainMonitor:
    """Running costs of one game: ``observe`` each tick; returns why to revert, or None."""

    dt: float
    cfg: MonitorConfig = field(default_factory=MonitorConfig)
    behaviour_sum: float = 0.0
    behaviour_ticks: int = 0
    running: float = math.nan  # running cost under the learned gain (NaN before the switch)
    peak_ratio: float = 0.0  # the largest running/baseline ratio seen under the learned gain

    @property
    def baseline(self) -> float:
        return self.behaviour_sum / self.behaviour_ticks if self.behaviour_ticks else math.nan

    def observe(self, cost: float, learned: bool) -> str | None:
        """One tick's cost [game units]; ``learned``: the learned gain produced this tick's input."""
        if not learned:
            if math.isfinite(cost):
                self.behaviour_sum += cost
                self.behaviour_ticks += 1
            return None
        if not math.isfinite(cost):
            return "tracking error or input not finite under the learned gain"
        base = self.baseline
        if self.cfg.factor <= 0 or not base > 0:
            return None
        a = min(self.dt / self.cfg.tau, 1.0)
        self.running = base if math.isnan(self.running) else self.running + a * (cost - self.running)
        ratio = self.running / base
        self.peak_ratio = max(self.peak_ratio, ratio)
        if ratio > self.cfg.factor:
            return (f"running cost {self.running:.3g} is {ratio:.1f}x the behaviour policy's {base:.3g} "
                    f"(limit {self.cfg.factor:g}x)")
        return None


def stage_cost(xi: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray) -> float:
    """ξᵀQξ + uᵀRu (NaN if anything is not finite)."""
    return float(xi @ Q @ xi + u @ R @ u)
