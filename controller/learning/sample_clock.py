"""Which tick of a regular sampling clock a stamped sample belongs to, when the stamps carry jitter.

An estimator samples on its own clock, every dt; the stamp a sample arrives with may be off by a few
milliseconds (our SITL's ``jitter``: up to 4 ms at 100 Hz). Judged against the previous stamp, the
interval carries the jitter of both and a 10-ms tick can look like 2 ms or 18 ms (a repeated or a lost
sample). Judged against the clock, whose phase the stamps themselves give (the circular mean of the
first stamps, then a slow average of each stamp's offset), the error is that of one stamp. Pure
computation, no I/O.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field


@dataclass
class SampleClock:
    """``tick(t)``: the index k of the clock tick phase + k·dt [s] that stamp t [s] belongs to, or None
    while the clock is being locked (before its ``acquire``-th stamp, which is tick 0) and when t is further than
    ``tolerance``·dt from every tick (a sample off the clock). After ``relock`` such stamps in a row the
    clock is locked again from the stamps that follow (its indices start anew).

    Locking needs no tick of any stamp: the phase is the circular mean of t modulo dt over the first
    stamps (lost samples do not matter). Then each accepted stamp's offset from its tick refines it
    (an average over about 1/``slow_gain`` stamps, which also follows a slow drift of the clock).
    """

    dt: float
    tolerance: float = 0.48  # of dt: rounding stays right for stamps up to this far off (jitter + phase error)
    acquire: int = 50
    slow_gain: float = 0.02
    relock: int = 3
    _phase: float | None = field(default=None, init=False)
    _sum: complex = field(default=0j, init=False)
    _seen: int = field(default=0, init=False)
    _misses: int = field(default=0, init=False)
    _last: tuple[float, int | None] | None = field(default=None, init=False)  # the previous stamp and its tick

    def __post_init__(self) -> None:
        if not self.dt > 0 or not 0 < self.tolerance < 0.5 or self.acquire < 1:
            raise ValueError(f"a sample clock needs dt > 0, a tolerance in (0, 0.5) and acquire >= 1, got "
                             f"{self.dt}, {self.tolerance}, {self.acquire}")

    @property
    def locked(self) -> bool:
        return self._phase is not None

    def periods(self, t: float) -> int | None:
        """Sampling periods from the previous stamp given to the clock to stamp t [s] (None: not a whole
        number, or the first stamp): by the clock's ticks once it is locked, before that by the interval
        between the two stamps (within 0.45·dt of a whole number of periods)."""
        last = self._last
        k = self.tick(t)
        self._last = (float(t), k)
        if last is None:
            return None
        if k is not None and last[1] is not None:
            return k - last[1]
        if k is None and self.locked:
            return None  # off the clock
        n = round((t - last[0]) / self.dt)
        return n if abs(t - last[0] - n * self.dt) <= 0.45 * self.dt else None

    def tick(self, t: float) -> int | None:
        t = float(t)
        if self._phase is None:
            self._sum += cmath.exp(2j * math.pi * t / self.dt)
            self._seen += 1
            if self._seen >= self.acquire:  # the tick nearest this stamp is tick 0
                frac = cmath.phase(self._sum) / (2 * math.pi) * self.dt
                self._phase = t - math.remainder(t - frac, self.dt)
                self._misses = 0
                return 0
            return None
        k = round((t - self._phase) / self.dt)
        off = t - self._phase - k * self.dt
        if abs(off) > self.tolerance * self.dt:
            self._misses += 1
            if self._misses >= self.relock:
                self._phase, self._sum, self._seen = None, 0j, 0
            return None
        self._misses = 0
        self._seen += 1
        self._phase += max(1.0 / self._seen, self.slow_gain) * off
        return k
