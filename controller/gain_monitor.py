"""In-flight watch over a learned gain: if the vehicle behaves worse under it than under the
behaviour policy, the behaviour gain comes back.

Validation (:func:`controller.learning.learner.validate`) checks learned weights against the data before the
switch; this checks them against the plant, after it. The baseline is what the behaviour policy
cost *recently, at its worst*: the game's stage cost c = ξᵀQξ + uᵀRu is averaged over 1-s blocks, and
the baseline is the largest block of the last ``window`` seconds before the switch, leaving out the
first ``settle`` seconds of the flight (the opening transient: the paper's 8-m climb would make it
28x too loose). The worst second rather than a typical one, because the learned gain will fly the
same gusts the behaviour policy met (in the paper scenario, its disturbance windows): a cost-based
watch cannot tell a gust from a bad gain, only a bounded rise from a growing one. Under the
learned gain the cost is averaged with time constant ``tau`` from the switch on (a bias-corrected
exponential average: the first tick's cost is the first estimate, nothing is assumed), and the gain
is given up when that average exceeds ``factor`` times the baseline, or when ξ or u is not finite.
Pure computation.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class MonitorConfig:
    """When a learned gain is given up (``factor`` ≤ 0 turns the watch off)."""

    factor: float = 4.0  # revert above this multiple of the behaviour policy's worst recent 1-s cost
    tau: float = 0.5  # [s] time constant of the running cost under the learned gain
    window: float = 60.0  # [s] the behaviour policy's recent flight the baseline is the worst block of
    block: float = 1.0  # [s] the blocks the cost is averaged over
    settle: float = 10.0  # [s] the opening transient, left out (unless nothing else was flown)

    def __post_init__(self) -> None:
        if not (self.tau > 0 and self.block > 0 and self.window >= self.block and self.settle >= 0):
            raise ValueError(f"monitor: tau and block must be > 0 s, window >= block, settle >= 0; got {self}")


@dataclass
class GainMonitor:
    """Running costs of one game: ``observe`` each tick; returns why to revert, or None."""

    dt: float  # [s] control period
    cfg: MonitorConfig = field(default_factory=MonitorConfig)
    running: float = math.nan  # running cost under the learned gain (NaN before the switch)
    peak_ratio: float = 0.0  # the largest running/baseline ratio seen under the learned gain
    _blocks: deque = field(init=False, repr=False)
    _block_sum: float = field(default=0.0, init=False, repr=False)
    _block_ticks: int = field(default=0, init=False, repr=False)
    _ticks: int = field(default=0, init=False, repr=False)  # ticks observed: the flight's time
    _early: float = field(default=math.nan, init=False, repr=False)  # worst block within the settle time
    _num: float = field(default=0.0, init=False, repr=False)  # bias-corrected average: Σ wᵢcᵢ and Σ wᵢ
    _den: float = field(default=0.0, init=False, repr=False)
    _learned: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        self._blocks = deque(maxlen=max(1, round(self.cfg.window / self.cfg.block)))
        self._per_block = max(1, round(self.cfg.block / self.dt))

    @property
    def baseline(self) -> float:
        """The behaviour policy's worst recent 1-s cost (NaN before its first block)."""
        return float(max(self._blocks)) if self._blocks else self._early

    def observe(self, cost: float, learned: bool) -> str | None:
        """One tick's cost [game units]; ``learned``: the learned gain produced this tick's input."""
        self._ticks += 1
        if not learned:
            self._learned = False
            if math.isfinite(cost):
                self._block_sum += cost
                self._block_ticks += 1
                if self._block_ticks == self._per_block:
                    mean = self._block_sum / self._block_ticks
                    if self._ticks * self.dt > self.cfg.settle:
                        self._blocks.append(mean)
                    else:
                        self._early = mean if math.isnan(self._early) else max(self._early, mean)
                    self._block_sum, self._block_ticks = 0.0, 0
            return None
        if not self._learned:  # the switch: a new average, nothing carried over
            self._learned, self._num, self._den = True, 0.0, 0.0
        if not math.isfinite(cost):
            return "tracking error or input not finite under the learned gain"
        base = self.baseline
        if self.cfg.factor <= 0 or not base > 0:
            return None
        a = min(self.dt / self.cfg.tau, 1.0)
        self._num = (1 - a) * self._num + a * cost
        self._den = (1 - a) * self._den + a
        self.running = self._num / self._den
        ratio = self.running / base
        self.peak_ratio = max(self.peak_ratio, ratio)
        if ratio > self.cfg.factor:
            return (f"running cost {self.running:.3g} is {ratio:.1f}x the behaviour policy's worst recent {base:.3g} "
                    f"(limit {self.cfg.factor:g}x)")
        return None


def stage_cost(xi: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray) -> float:
    """ξᵀQξ + uᵀRu (NaN if anything is not finite)."""
    return float(xi @ Q @ xi + u @ R @ u)
