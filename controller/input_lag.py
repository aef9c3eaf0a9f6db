"""The actuator's lag, found from the data: what a model-free learner needs of its input channel.

A game's input is what the controller *commanded*; the plant gets it through its actuators (rotor
speeds that follow their setpoint with a first-order lag τ, an autopilot's thrust path). A 2-state
critic cannot hold that third state: fed the commanded input, the regression folds the lag into P
(measured: rotor lag 20 ms, rigid body, mass × 1.3 -> the vertical entries of P 6-7 % off while
K is within 0.7 %). The lag is one number and the data say which: over short runs of intervals
the rates' increments are linear in the rate and in the input the plant *got*,

    Σ Δẏ = a Σ∫ẏ + b Σ∫u_τ + c Σh (+ Γ Σ∫s)     (per axis, ``chunk`` intervals summed;
                                                  s: a nonlinear plant's known signals, if given),

so for each candidate τ (a bank of first-order filters of the command, run from the first tick)
that fit's residual is computed, and the τ with the smallest one is taken if it beats τ = 0 by a
clear margin (else 0: nothing changes). No model, no vehicle file: a, b, c are fitted and thrown
away; only τ is kept. The learner then sees the command filtered by τ. Pure computation.

Filtering: the command a is held over each interval of h [s]; the filter state s (the actuator's
output) obeys τ ṡ = a - s exactly, so at a node θh of the interval s = a + (s₀ - a) e^(-θh/τ).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.irl import GAUSS_NODES, GAUSS_WEIGHTS


@dataclass(frozen=True)
class LagSettings:
    """Where and how finely to look: candidates 0, step, … max [s]; the intervals whose start lies in
    [start, end) [s] of flight time are used (after the opening transient; decided at ``end``); runs of
    ``chunk`` intervals no longer than ``max_interval`` [s]; a τ > 0 is taken only if its residual is
    below (1 - ``min_gain``) of τ = 0's."""

    max: float = 0.1
    step: float = 0.0025
    start: float = 10.0
    end: float = 25.0
    chunk: int = 10
    max_interval: float = 0.06
    min_gain: float = 0.2

    def __post_init__(self) -> None:
        if not (self.step > 0 and self.max >= self.step):
            raise ValueError(f"lag candidates need step > 0 and max >= step, got step {self.step}, max {self.max}")
        if not (0 <= self.start < self.end):
            raise ValueError(f"lag estimate needs 0 <= start < end [s], got {self.start}, {self.end}")
        if self.chunk < 1 or not 0 < self.min_gain < 1:
            raise ValueError(f"lag estimate needs chunk >= 1 and 0 < min_gain < 1, got {self.chunk}, {self.min_gain}")

    @property
    def taus(self) -> np.ndarray:
        return self.step * np.arange(int(round(self.max / self.step)) + 1)


class InputLag:
    """A bank of first-order filters of one game's actuator command (k,) and the fit that picks one.

    Per interval: :meth:`nodes` (the filtered command at its Gauss nodes, every candidate), then
    :meth:`observe` with the rates at both ends and each candidate's ∫u over it, then :meth:`advance`.
    ``tau`` [s] is 0 until :meth:`observe` has seen ``end``; then the chosen candidate's, for good.
    """

    def __init__(self, k: int, d: int, settings: LagSettings | None = None, extra: int = 0) -> None:
        self.settings = settings or LagSettings()
        self.taus = self.settings.taus
        c = len(self.taus)
        self.state: np.ndarray | None = None  # (c, k): each candidate's actuator output now
        p = 3 + int(extra)  # regressors per axis: ∫ẏ, ∫u, h and the caller's known signals (shared by the axes)
        self._A = np.zeros((c, d, p, p))  # per candidate and axis: XᵀX of the chunked fit
        self._b = np.zeros((c, d, p))
        self._yy = np.zeros(d)
        self._run = np.zeros((c, d, p + 1))  # the chunk being summed: the regressors, then ΣΔẏ
        self._n = 0
        self.chunks = 0
        self.index: int | None = None  # the chosen candidate, once decided
        self.residuals: np.ndarray | None = None  # each candidate's relative residual at the decision
        self.reason = ""

    @property
    def decided(self) -> bool:
        return self.index is not None

    @property
    def tau(self) -> float:
        """The lag the learner's input is filtered with [s] (0 before the decision)."""
        return self._tau

    _tau = 0.0

    def _gains(self, h: float) -> np.ndarray:
        """e^(-θh/τ) at the Gauss nodes, (c, G); a candidate τ = 0 passes the command (gain 0)."""
        out = np.zeros((len(self.taus), len(GAUSS_NODES)))
        pos = self.taus > 0
        out[pos] = np.exp(-h * GAUSS_NODES[None, :] / self.taus[pos, None])
        return out

    def nodes(self, h: float, a: np.ndarray) -> np.ndarray:
        """The actuator output at the Gauss nodes of the coming interval of h [s], command a (k,) held:
        (c, G, k), c the candidates (1 once decided: the bank keeps only the chosen filter). At the first
        call the filters start settled at a."""
        if self.index is not None and len(self.taus) > 1:
            self.taus, self.state = self.taus[[self.index]], self.state[[self.index]]
        a = np.asarray(a, dtype=float)
        if self.state is None:
            self.state = np.repeat(a[None], len(self.taus), axis=0)
        e = self._gains(h)[:, :, None]
        return a[None, None] + (self.state[:, None, :] - a[None, None]) * e

    def chosen(self, nodes: np.ndarray) -> np.ndarray:
        """The learner's row of :meth:`nodes`' output: candidate 0 (the command itself) until decided."""
        return nodes[0 if self.index is None or len(nodes) == 1 else self.index]

    def advance(self, h: float, a: np.ndarray) -> None:
        """Move every filter to the end of the interval of h [s] with command a held."""
        a = np.asarray(a, dtype=float)
        if self.state is None:
            self.state = np.repeat(a[None], len(self.taus), axis=0)
        e = np.zeros(len(self.taus))
        pos = self.taus > 0
        e[pos] = np.exp(-h / self.taus[pos])
        self.state = a[None] + (self.state - a[None]) * e[:, None]

    def observe(self, t0: float, h: float, yd0: np.ndarray, yd1: np.ndarray, u_int: np.ndarray,
                extra: np.ndarray | None = None) -> bool:
        """One interval [t0, t0 + h] [s]: rates ẏ at its ends (d,), each candidate's ∫u (c, d) and, if
        the bank was built with ``extra`` > 0, each candidate's integrals of known signals with unknown
        coefficients (c, extra) (controller/known_terms.py: a nonlinear plant's products, which would
        otherwise pull the fit's residual and so the choice). Returns True on the interval at which the
        choice is made (the learner then starts its data afresh if τ > 0)."""
        if self.decided:
            return False
        s = self.settings
        if t0 >= s.end:
            self._decide()
            return True
        if t0 < s.start or not 0 < h <= s.max_interval:
            self._n = 0
            self._run[:] = 0.0
            return False
        yd0, yd1 = np.asarray(yd0, dtype=float), np.asarray(yd1, dtype=float)
        r = self._run
        r[:, :, 0] += 0.5 * (yd0 + yd1) * h
        r[:, :, 1] += u_int
        r[:, :, 2] += h
        if extra is not None:
            r[:, :, 3:-1] += np.asarray(extra, dtype=float)[:, None, :]
        r[:, :, -1] += yd1 - yd0
        self._n += 1
        if self._n == s.chunk:
            X = r[:, :, :-1]
            self._A += X[:, :, :, None] * X[:, :, None, :]
            self._b += X * r[:, :, -1:]
            self._yy += r[0, :, -1] ** 2
            self.chunks += 1
            self._n = 0
            r[:] = 0.0
        return False

    def _decide(self) -> None:
        s = self.settings
        if self.chunks < 10 or not np.all(self._yy > 0):
            self.index = 0
            self.reason = f"input lag not estimated ({self.chunks} runs of {s.chunk} intervals): taken as 0"
            return
        p = self._A.shape[-1]
        th = np.linalg.solve(self._A + 1e-12 * np.eye(p) * np.trace(self._A, axis1=2, axis2=3)[..., None, None] / p,
                             self._b[..., None])[..., 0]
        rss = self._yy[None] - np.einsum("cdi,cdi->cd", th, self._b)
        rel = np.sum(np.maximum(rss, 0.0) / self._yy[None], axis=1)  # (c,): every axis weighs alike
        self.residuals = rel
        best = int(np.argmin(rel))
        if best > 0 and rel[best] < (1.0 - s.min_gain) * rel[0]:
            self.index, self._tau = best, float(self.taus[best])
            self.reason = (f"input lag {1e3 * self.taus[best]:.1f} ms estimated from the data (fit residual "
                           f"{rel[best] / rel[0]:.2g} of no lag's, {self.chunks} runs)")
        else:
            self.index = 0
            self.reason = f"no input lag found in the data (best candidate {1e3 * self.taus[best]:.1f} ms)"


def interval_integral(u_nodes: np.ndarray, h: float) -> np.ndarray:
    """∫u over an interval of h [s] from its values at the Gauss nodes (..., G, d) -> (..., d)."""
    return h * np.einsum("g,...gd->...d", GAUSS_WEIGHTS, u_nodes)
