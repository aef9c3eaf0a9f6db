"""The exploration signal added to the behaviour policy (SPEC §6).

Without it the off-policy regression is rank-deficient (ũ = u - û is a linear function of ξ, and
at j = 0 identically zero). It is a sum of sinusoids per input channel with frequencies spread
log-uniformly over a band and seeded phases, switched off smoothly once the learned policy flies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Exploration:
    """e(t) = fade(t) · Σ_j a/√n sin(ω_j t + φ_j) per channel.

    amplitude: RMS-ish size per channel (input units: m/s² for the position game, N m for the
    attitude game); band [rad/s]; ``terms`` sinusoids per channel; ``seed`` fixes the phases.
    """

    amplitude: float
    channels: int = 3
    band: tuple[float, float] = (0.5, 10.0)
    terms: int = 6
    seed: int = 0
    fade_time: float = 2.0  # [s] ramp to zero after stop(), and to a new scale after boost()
    _stop_t: float | None = field(default=None, init=False)
    scale: float = field(default=1.0, init=False)  # the amplitude's multiple now asked for
    _ramp: tuple[float, float, float] = field(default=(-math.inf, 1.0, 1.0), init=False)  # (t, from, to)
    _ahead: tuple[float, np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)  # see prepare()

    def __post_init__(self) -> None:
        if self.amplitude < 0 or self.terms < 1 or not 0 < self.band[0] < self.band[1]:
            raise ValueError("exploration needs amplitude >= 0, terms >= 1 and a band 0 < lo < hi")
        rng = np.random.default_rng(self.seed)
        lo, hi = self.band
        self._w = np.exp(rng.uniform(math.log(lo), math.log(hi), (self.channels, self.terms)))
        self._phi = rng.uniform(0.0, 2 * math.pi, (self.channels, self.terms))
        self._a = self.amplitude / math.sqrt(self.terms)

    @property
    def frequencies(self) -> np.ndarray:
        """Every sinusoid's frequency [rad/s], all channels (channels, terms)."""
        return self._w.copy()

    def stop(self, t: float) -> None:
        """Fade out from time t [s] (idempotent)."""
        if self._stop_t is None:
            self._stop_t = t

    def boost(self, factor: float, t: float, cap: float) -> float:
        """Raise the amplitude by ``factor`` from time t [s] (ramped over fade_time), to at most ``cap``
        times the configured one; returns the new scale."""
        now = self.scale_at(t)
        self.scale = min(self.scale * factor, cap)
        self._ramp = (t, now, self.scale)
        return self.scale

    def scale_at(self, t: float) -> float:
        """The amplitude's multiple at time t [s] (the boost ramped in)."""
        t0, a, b = self._ramp
        if self.fade_time <= 0 or t >= t0 + self.fade_time:
            return b
        return a + (b - a) * max(0.0, t - t0) / self.fade_time

    def restart(self) -> None:
        self._stop_t = None

    @property
    def active(self) -> bool:
        return self._stop_t is None

    def multiple(self, t: float) -> float:
        """The amplitude's multiple of the configured one at time t [s]: the boost, and the fade after stop()."""
        fade = 1.0
        if self._stop_t is not None:
            fade = max(0.0, 1.0 - (t - self._stop_t) / self.fade_time) if self.fade_time > 0 else 0.0
        return fade * self.scale_at(t)

    def _sum_of_sines(self, t: float) -> np.ndarray:
        """Σ_j sin(ω_j t + φ_j) per channel at t [s]."""
        return np.sin(self._w * t + self._phi).sum(axis=1)

    def _sines(self, t: float) -> np.ndarray:
        """:meth:`_sum_of_sines` at t [s]: what prepare(t) computed, if it was for t."""
        ahead, self._ahead = self._ahead, None
        return ahead[1] if ahead is not None and ahead[0] == t else self._sum_of_sines(t)

    def prepare(self, t: float) -> None:
        """The sinusoids at t [s] ahead of the call for t (they depend on t alone; the scale is applied then)."""
        self._ahead = (t, self._sum_of_sines(t))

    def __call__(self, t: float) -> np.ndarray:
        k = self.multiple(t)
        if k == 0.0:
            self._ahead = None
            return np.zeros(self.channels)
        return k * self._a * self._sines(t)
