"""Learning in calm phases: which stretches of a flight the model-free learner may use.

The model-free regression has no term for an external force or torque that changes during the
data (its constant term absorbs only a steady one), so windows flown while such a disturbance
comes, goes or varies would bias the learned game. The gate finds them from the data alone: the
flight is cut into blocks (default 2 s) and a block is *calm* when the mean tracking error of every
game in it (the position error, the attitude error) lies within ``z`` robust standard deviations
(1.4826 MAD) of that game's median over all blocks so far. A window is used only if every block
within ``margin`` seconds of it is calm. An external disturbance moves the mean error, and so does
the opening transient of a flight; the exploration, being zero-mean, does not. Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class CalmGate:
    """Block means of each game's error; ``verdict(t0, t1)`` for a window [t0, t1] [s].

    games: how many games report (each calls :meth:`observe` every tick with its error sample);
    block [s]; z; margin [s]; min_blocks: complete blocks of every game before any verdict.
    """

    games: int = 2
    block: float = 2.0
    z: float = 3.0
    margin: float = 6.0
    min_blocks: int = 10
    _origin: float | None = field(default=None, init=False)
    _sums: list = field(default_factory=list, init=False)
    _count: list = field(default_factory=list, init=False)
    _means: list = field(default_factory=list, init=False)  # per game: list of complete block means (d,)

    def __post_init__(self) -> None:
        if self.games < 1 or not self.block > 0 or not self.z > 0 or self.margin < 0 or self.min_blocks < 3:
            raise ValueError("calm gate needs games >= 1, block > 0, z > 0, margin >= 0, min_blocks >= 3")
        self._sums = [None] * self.games
        self._count = [0] * self.games
        self._current = [0] * self.games
        self._means = [[] for _ in range(self.games)]
        self._retired: list[int | None] = [None] * self.games  # block from which a game no longer reports

    def retire(self, game: int) -> None:
        """``game`` stops reporting (its learner is done): later blocks are judged on the others."""
        if self._retired[game] is None:
            self._retired[game] = len(self._means[game])

    def _block(self, t: float) -> int:
        return int(math.floor((t - self._origin) / self.block + 1e-9))

    def observe(self, game: int, t: float, e: np.ndarray) -> None:
        """One error sample of ``game`` at time t (blocks are aligned on the first time seen)."""
        if self._origin is None:
            self._origin = float(t)
        k = self._block(t)
        means = self._means[game]
        if self._sums[game] is None:
            self._sums[game] = np.zeros(len(e))
            self._current[game] = k
            while len(means) < k:  # this game started late: earlier blocks are unknown (never calm)
                means.append(np.full(len(e), np.nan))
        while k > self._current[game]:  # close the block (a gap leaves a NaN block: not calm)
            n = self._count[game]
            means.append(self._sums[game] / n if n else np.full(len(e), np.nan))
            self._sums[game] = np.zeros(len(e))
            self._count[game] = 0
            self._current[game] += 1
        self._sums[game] += e
        self._count[game] += 1

    @property
    def complete(self) -> int:
        """Blocks complete for every game still reporting."""
        live = [len(m) for m, r in zip(self._means, self._retired) if r is None]
        return min(live) if live else max(len(m) for m in self._means)

    def calm_blocks(self) -> np.ndarray:
        """(complete,) bool: every game's block mean within z robust σ of its median (a retired game
        is judged up to its last block only)."""
        n = self.complete
        ok = np.ones(n, dtype=bool)
        for means, retired in zip(self._means, self._retired):
            if retired is not None:
                means = means[:retired]
            a = np.array(means[:n])
            if len(a) < n:  # retired: blocks after it are judged without this game
                a = np.concatenate([a, np.full((n - len(a), a.shape[1] if a.ndim == 2 and len(a) else 3), np.nan)]) \
                    if len(a) else np.full((n, 3), np.nan)
                pad = np.arange(n) >= (retired or 0)
            else:
                pad = np.zeros(n, dtype=bool)
            good = np.all(np.isfinite(a), axis=1)
            if good.sum() < 3:
                if retired is not None:
                    continue  # retired before it had blocks to judge by (e.g. disabled from the start)
                return np.zeros(n, dtype=bool)
            med = np.median(a[good], axis=0)
            mad = 1.4826 * np.median(np.abs(a[good] - med), axis=0)
            calm = good & np.all(np.abs(np.where(np.isfinite(a), a, np.inf) - med) <= self.z * np.maximum(mad, 1e-12), axis=1)
            ok &= calm | pad
        return ok

    def verdict(self, t0: float, t1: float) -> bool | None:
        """True: [t0, t1] may be used; False: not calm; None: not decidable yet (wait)."""
        if self._origin is None:
            return None
        first, last = self._block(t0 - self.margin), self._block(t1 + self.margin)
        if self.complete < max(self.min_blocks, last + 1):
            return None
        ok = self.calm_blocks()
        return bool(np.all(ok[max(first, 0):last + 1])) and first >= 0
