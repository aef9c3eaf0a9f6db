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

The unknown input c may vary (the paper's disturbance comes, varies and goes inside the fit's 15 s):
each block of ``block`` seconds has a c and a trend of its own, eliminated from the block's runs
(as the learner does, controller/learning/unknown_input.py), and a block that even those do not explain (a
disturbance switching on inside it) is left out of the choice.

Filtering: the command a is held over each interval of h [s]; the filter state s (the actuator's
output) obeys τ ṡ = a - s exactly, so at a node θh of the interval s = a + (s₀ - a) e^(-θh/τ).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.learning.irl import GAUSS_NODES, GAUSS_WEIGHTS

#: optional known signals are kept when the fit with them leaves at most this fraction of the linear fit's
#: residual (measured: a rigid body flown in Euler angles, 0.006 in calm air and 0.023 in the paper scenario;
#: a paper plant, which is linear, 0.91)
TERMS_GAIN = 0.5
#: and only where the linear fit leaves more than this (relative residual summed over the axes): a linear
#: plant's fit is exact to ~1e-6, and more regressors always fit its rounding a little better
TERMS_FLOOR = 1e-3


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
    block: float = 1.0  # [s] runs over which the unknown input is a constant and a trend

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

    def __init__(self, k: int, d: int, settings: LagSettings | None = None, extra: int = 0,
                 optional: bool = False, cols: tuple[tuple[int, ...], ...] | None = None) -> None:
        self.settings = settings or LagSettings()
        self.extra = int(extra)
        #: (d, extra) 1 where axis a's fit takes known signal j (``cols``: each axis' columns; None: all)
        self._mask = None if cols is None else np.array([[float(j in c) for j in range(self.extra)] for c in cols])
        #: the known signals are a question to the data, not a given: the fit is made with and without them,
        #: and they are kept only if they explain most of what the linear fit leaves (``terms`` says which)
        self.optional = bool(optional) and self.extra > 0
        self.terms = self.extra > 0 and not self.optional  # whether the known signals are in the chosen fit
        self.taus = self.settings.taus
        c = len(self.taus)
        self.state: np.ndarray | None = None  # (c, k): each candidate's actuator output now
        p = 3 + int(extra)  # regressors per axis: ∫ẏ, ∫u, h and the caller's known signals (those of its ``cols``)
        self._run = np.zeros((c, d, p + 1))  # the chunk being summed: the regressors, then ΣΔẏ
        self._run_t = 0.0  # [s] Σ h·t of the chunk's intervals (their mid times, weighted)
        self._n = 0
        self._block: int | None = None  # the block the chunks being collected belong to
        self._rows: list[tuple[np.ndarray, float]] = []  # its chunks: (c, d, p + 1) sums, mid time [s]
        self._blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per block: XᵀX, Xᵀy, yᵀy
        self.chunks = 0
        self.blocks_left_out = 0  # blocks of runs the fit did not explain, at the decision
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
        coefficients (c, extra) (controller/learning/known_terms.py: a nonlinear plant's products, which would
        otherwise pull the fit's residual and so the choice). Returns True on the interval at which the
        choice is made (the learner then starts its data afresh if τ > 0)."""
        if self.decided:
            return False
        s = self.settings
        if t0 >= s.end:
            self._decide()
            return True
        if t0 < s.start or not 0 < h <= s.max_interval:
            self._n, self._run_t = 0, 0.0
            self._run[:] = 0.0
            return False
        block = int(np.floor(t0 / s.block))
        if self._block is not None and block != self._block:
            self._close_block()
        self._block = block
        yd0, yd1 = np.asarray(yd0, dtype=float), np.asarray(yd1, dtype=float)
        r = self._run
        self._run_t += h * (t0 + 0.5 * h)
        r[:, :, 0] += 0.5 * (yd0 + yd1) * h
        r[:, :, 1] += u_int
        r[:, :, 2] += h
        if extra is not None:
            x = np.asarray(extra, dtype=float)[:, None, :]
            r[:, :, 3:-1] += x if self._mask is None else x * self._mask[None]
        r[:, :, -1] += yd1 - yd0
        self._n += 1
        if self._n == s.chunk:
            self._rows.append((r.copy(), self._run_t / r[0, 0, 2]))
            self.chunks += 1
            self._n = 0
            self._run_t = 0.0
            r[:] = 0.0
        return False

    def _close_block(self) -> None:
        """The block's runs with its own constant input and trend projected out, as normal equations."""
        rows, self._rows = self._rows, []
        self._n, self._run_t = 0, 0.0
        self._run[:] = 0.0
        if len(rows) < 4:  # too few runs to say anything beyond their own input
            return
        R = np.stack([r for r, _ in rows])  # (k, c, d, p + 1)
        t = np.array([tm for _, tm in rows])
        h = R[:, 0, 0, 2]  # (k,): each run's Σh, the same for every candidate and axis
        E = np.stack([h, h * (t - t.mean())], axis=1)  # the block's input: a constant and a trend
        q, _ = np.linalg.qr(E)
        R = R - np.einsum("ki,ji,j...->k...", q, q, R)  # every column and ΣΔẏ, within the block
        R[..., 2] = 0.0  # exactly: what remains of the constant is rounding
        X, y = R[..., :-1], R[..., -1]
        self._blocks.append((np.einsum("kcdi,kcdj->cdij", X, X), np.einsum("kcdi,kcd->cdi", X, y),
                             np.einsum("kd,kd->d", y[:, 0], y[:, 0])))

    def _fit(self, use: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fit of the blocks ``use`` on the first ``p`` regressors: per candidate and axis θ, the
        per-block residuals (blocks, c, d) relative to each block's ΣΔẏ², and the pooled yᵀy (d,)."""
        A = sum(a for (a, _, _), u in zip(self._blocks, use) if u)[..., :p, :p]
        bb = sum(b for (_, b, _), u in zip(self._blocks, use) if u)[..., :p]
        yy = sum(y for (_, _, y), u in zip(self._blocks, use) if u)
        th = np.linalg.solve(A + 1e-12 * np.eye(p) * np.trace(A, axis1=2, axis2=3)[..., None, None] / p, bb[..., None])[..., 0]
        per = np.array([(y[None] - 2 * np.einsum("cdi,cdi->cd", th, b[..., :p])
                         + np.einsum("cdi,cdij,cdj->cd", th, a[..., :p, :p], th)) / np.maximum(y[None], 1e-300)
                        for a, b, y in self._blocks])
        return th, per, yy

    def _residuals(self, p: int) -> tuple[np.ndarray, int]:
        """Each candidate's relative residual (c,) on the blocks the fit on ``p`` regressors explains, and
        how many blocks it left out."""
        nb = len(self._blocks)
        use = self._explained(nb, p)
        _, per, yy = self._fit(use, p)
        rss = np.sum(per[use] * np.array([y for _, _, y in self._blocks])[use][:, None, :], axis=0)  # (c, d)
        return np.sum(np.maximum(rss, 0.0) / yy[None], axis=1), int(nb - use.sum())  # every axis weighs alike

    def _explained(self, nb: int, p: int) -> np.ndarray:
        """The blocks the fit explains (bool, nb): a block that no candidate explains (an input that jumps
        inside it, a disturbance that is not an input) is left out. Judged robustly, as the learner's blocks
        (controller/learning/unknown_input.py): fits of overlapping stretches of blocks, the best by its better half of
        block residuals, refitted on that half until it stays; then a block is out if its residual (its best
        candidate's worst axis) is over 20 times the kept half's median."""
        def judge(use: np.ndarray) -> np.ndarray:
            return np.max(np.min(self._fit(use, p)[1], axis=1), axis=1)

        h = max(3, (nb + 1) // 2)
        length = min(nb, max(3, nb // 3))
        best = None
        for first in range(0, nb - length + 1, max(1, length // 2)):
            use = np.zeros(nb, dtype=bool)
            use[first:first + length] = True
            worst = judge(use)
            if best is None or np.sort(worst)[:h].mean() < np.sort(best)[:h].mean():
                best = worst
        worst, use = best, np.zeros(nb, dtype=bool)
        for _ in range(8):
            new = np.zeros(nb, dtype=bool)
            new[np.argsort(worst, kind="stable")[:h]] = True
            if np.array_equal(new, use):
                break
            use = new
            worst = judge(use)
        return worst <= 20.0 * np.median(worst[use])

    def _decide(self) -> None:
        s = self.settings
        if self._block is not None:
            self._close_block()
        nb = len(self._blocks)
        if self.chunks < 10 or nb < 3 or not np.all(sum(y for _, _, y in self._blocks) > 0):
            self.index = 0
            self.reason = f"input lag not estimated ({self.chunks} runs of {s.chunk} intervals): taken as 0"
            return
        p = 3 + self.extra
        rel, self.blocks_left_out = self._residuals(p)
        terms = ""
        if self.optional:
            linear, out = self._residuals(3)
            self.terms = bool(np.min(linear) > TERMS_FLOOR and np.min(rel) < TERMS_GAIN * np.min(linear))
            terms = (f"; known terms {'kept' if self.terms else 'not kept'} (fit residual "
                     f"{np.min(rel) / max(np.min(linear), 1e-300):.2g} of the linear fit's)")
            if not self.terms:
                rel, self.blocks_left_out = linear, out
        self.residuals = rel
        best = int(np.argmin(rel))
        if best > 0 and rel[best] < (1.0 - s.min_gain) * rel[0]:
            self.index, self._tau = best, float(self.taus[best])
            self.reason = (f"input lag {1e3 * self.taus[best]:.1f} ms estimated from the data (fit residual "
                           f"{rel[best] / rel[0]:.2g} of no lag's, {self.chunks} runs){terms}")
        else:
            self.index = 0
            self.reason = f"no input lag found in the data (best candidate {1e3 * self.taus[best]:.1f} ms){terms}"


def interval_integral(u_nodes: np.ndarray, h: float) -> np.ndarray:
    """∫u over an interval of h [s] from its values at the Gauss nodes (..., G, d) -> (..., d)."""
    return h * np.einsum("g,...gd->...d", GAUSS_WEIGHTS, u_nodes)
