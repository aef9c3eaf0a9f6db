"""Instrumental variables for the model-free regression: rows that the measurement noise cannot reach.

Least squares on the weak-form Bellman rows (:mod:`controller.learning.model_free`) is biased when the
measured ξ carries *slow* noise (an estimator's Gauss-Markov velocity error of τ ≈ 1 s, and the
position error that integrates it): the noise in a regressor is correlated with the noise in the
same row's equation error within a window, which no window length averages out, and the
second-difference estimate of :mod:`controller.learning.sample_noise` cannot see it (it finds white noise
only). Measured: the error of P stays at 3-13 % however long the flight (docs/model-free.md).

The instruments are the same rows built from a *noise-free* prediction ξ̂, û of the signals: a
linear regression (the first stage) of the measured [ξ, u] on signals the learner knows exactly
and the sensor noise does not touch — sines and cosines at every tone the controller injects (both
games' explorations, each scaled by its amplitude multiple at the time) and the reference with its
derivatives (the controller generates it). For a
linear time-invariant closed loop the steady response to those inputs lies in that span exactly.
Any such prediction gives a consistent estimate (the noise is independent of the probe and of the
reference); a better one gives a smaller variance. With Z the instrument rows and X, C the measured
ones, θ = (ZᵀX)⁻¹ZᵀC, posed as least squares on the projections Π_Z X, Π_Z C so that any solver
of the learner (R3F2 included) returns it. Pure functions.
"""

from __future__ import annotations

import numpy as np

from controller.learning.irl import GAUSS_NODES
from controller.learning.model_free import MFMoments, WeakWindow


def design(t: np.ndarray, freqs: np.ndarray, ref: np.ndarray, amp: np.ndarray | None = None) -> np.ndarray:
    """First-stage regressors at times t (...,) [s]: [1, a·sin ω t, a·cos ω t (ω in ``freqs`` [rad/s],
    a in ``amp`` (..., len(freqs)): each tone's amplitude multiple then, default 1), the reference
    ``ref`` (..., 3, d): y_r, ẏ_r, ÿ_r flattened] -> (..., 1 + 2·len(freqs) + 3d)."""
    t = np.asarray(t, dtype=float)[..., None]
    ph = t * np.asarray(freqs, dtype=float)
    sn, cs = np.sin(ph), np.cos(ph)
    if amp is not None:
        sn, cs = sn * amp, cs * amp
    r = np.asarray(ref, dtype=float)
    return np.concatenate([np.ones(t.shape), sn, cs, r.reshape(r.shape[:-2] + (-1,))], axis=-1)


def first_stage(D: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(p, q) least-squares coefficients of the signals Y (k, q) on the regressors D (k, p), minimum
    norm where a regressor never varied (a reference component that stays constant)."""
    s = np.sqrt(np.mean(D * D, axis=0))
    s = np.where(s > 0, s, 1.0)
    return np.linalg.lstsq(D / s, Y, rcond=1e-10)[0] / s[:, None]


def instrument_moments(node_t: np.ndarray, node_ref: np.ndarray, node_y: np.ndarray, starts: np.ndarray,
                       freqs: np.ndarray, window: WeakWindow, terms: np.ndarray,
                       t0: np.ndarray, t1: np.ndarray, amp: np.ndarray | None = None) -> MFMoments:
    """The weak-form moments of every window built from the first stage's prediction ξ̂, û = D·coef.

    node_t (S, G) [s]: the Gauss-node times of each stored tick interval; node_ref (S, G, 3, d): the
    reference there; node_y (S, G, n + m): the measured [ξ, u] there; starts (N,): the interval each
    window begins at (a window covers ``ticks`` consecutive intervals); terms (nc, 2): the critic's
    monomials; amp (S, len(freqs)): each tone's amplitude multiple over each interval (default 1). The
    first stage is fitted on the intervals the windows cover (not the take-off, nor a disturbance the
    calm gate left out). Returns :class:`MFMoments`."""
    starts = np.asarray(starts, dtype=np.int64)
    D = design(node_t, freqs, node_ref, None if amp is None else np.asarray(amp)[:, None, :])  # (S, G, p)
    covered = np.zeros(len(node_t) + 1, dtype=np.int64)
    np.add.at(covered, starts, 1)
    np.add.at(covered, starts + window.ticks, -1)
    covered = np.cumsum(covered[:-1]) > 0
    p = D.shape[-1]
    coef = first_stage(D[covered].reshape(-1, p), node_y[covered].reshape(-1, node_y.shape[-1]))
    n = 2 * node_ref.shape[-1]
    V = D @ coef  # (S, G, n + m)
    xi, u = V[..., :n], V[..., n:]
    d = node_ref.shape[-1]
    acc, vel = node_ref[:, :, 2, :], node_ref[:, :, 1, :]
    chans = np.concatenate([
        xi[..., terms[:, 0]] * xi[..., terms[:, 1]],  # nc: φ_c(ξ̂), for -∫k'φ
        (xi[..., :, None] * xi[..., None, :]).reshape(xi.shape[:2] + (-1,)),  # n·n
        (u[..., :, None] * xi[..., None, :]).reshape(xi.shape[:2] + (-1,)),  # m·n
        xi,  # n
        (xi[..., :, None] * acc[..., None, :]).reshape(xi.shape[:2] + (-1,)),  # n·d
        (xi[..., :, None] * vel[..., None, :]).reshape(xi.shape[:2] + (-1,)),  # n·d
    ], axis=-1)  # (S, G, c)
    nc, m = terms.shape[0], u.shape[-1]
    crit = -_windowed(chans[:, :, :nc], window.kd, starts)
    rest = _windowed(chans[:, :, nc:], window.k, starts)
    N = len(starts)
    i = 0

    def take(size: int, shape: tuple[int, ...]) -> np.ndarray:
        nonlocal i
        out = rest[:, i:i + size].reshape((N,) + shape)
        i += size
        return out

    Sxx = take(n * n, (n, n))
    Sux = take(m * n, (m, n))
    Sx = take(n, (n,))
    Sxa = take(n * d, (n, d))
    Sxv = take(n * d, (n, d))
    return MFMoments(crit, Sxx, Sux, Sx, Sxa, Sxv, np.asarray(t0, dtype=float), np.asarray(t1, dtype=float))


def _windowed(chans: np.ndarray, w: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Σ_i Σ_g w[i, g]·chans[j + i, g, :] for each j in ``starts``: (N, c), by FFT correlation (all
    windows at once, no (N, M, c) copy; numpy's FFT: scipy.signal would cost every program that
    imports the controller a second at start-up)."""
    S, M = chans.shape[0], w.shape[0]
    n = S + M - 1
    acc = 0.0
    for g in range(w.shape[1]):
        acc = acc + np.fft.rfft(chans[:, g, :], n, axis=0) * np.fft.rfft(w[::-1, g], n)[:, None]
    return np.fft.irfft(acc, n, axis=0)[M - 1:S][starts]


def project(Z: np.ndarray, X: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Π_Z X, Π_Z C: least squares on them is the instrumental-variable estimate (ZᵀX)⁻¹ZᵀC when Z
    has as many columns as X (two-stage least squares when it has more)."""
    s = np.sqrt(np.mean(Z * Z, axis=0))
    keep = s > 1e-12 * max(float(s.max()), 1e-300)
    Zs = Z[:, keep] / s[keep]
    Q, _ = np.linalg.qr(Zs)
    return Q @ (Q.T @ X), Q @ (Q.T @ C)


class InstrumentRecord:
    """What the instruments are built from, kept per tick interval of a learner's regular samples: the
    interval's start [s], the reference at its Gauss nodes (G, 3, d), the measured [ξ, u] there
    (G, n + m) and each tone's amplitude multiple over it; and, per accepted window, the interval it
    begins at. ``moments(n, mom)`` gives the instruments of the first n windows (cached); ``job(n, mom)``
    the same as a function of nothing that may run on another thread while intervals are added.

    Intervals are rows of buffers that grow by doubling and are only ever appended to, so the rows a
    job reads (a view of the first S) are never written again."""

    def __init__(self, freqs: list[np.ndarray], dt: float, window: WeakWindow, terms: np.ndarray) -> None:
        self.freqs = np.concatenate(freqs)
        self._group = np.concatenate([np.full(len(f), i) for i, f in enumerate(freqs)])
        self.dt, self.window, self.terms = float(dt), window, terms
        self._n = 0
        self._buf: dict[str, np.ndarray] | None = None  # t (S,), ref (S, G, 3, d), y (S, G, n + m), amp (S, tones)
        self.first: list[int] = []  # per accepted window: the interval it begins at
        self._cache: tuple[int, MFMoments] | None = None

    @property
    def intervals(self) -> int:
        return self._n

    def fresh(self) -> "InstrumentRecord":
        """An empty record of the same probes, period, window and critic terms."""
        groups = [self.freqs[self._group == g] for g in range(int(self._group.max()) + 1)]
        return InstrumentRecord(groups, self.dt, self.window, self.terms)

    def add(self, t0: float, ref_nodes: np.ndarray, y_nodes: np.ndarray, scale: np.ndarray) -> None:
        """One interval of dt from t0 [s]; ``scale``: each probe's amplitude multiple over it."""
        amp = np.asarray(scale, dtype=float)[self._group]
        if self._buf is None or self._n == len(self._buf["t"]):
            self._grow({"t": (), "ref": np.shape(ref_nodes), "y": np.shape(y_nodes), "amp": amp.shape})
        b, i = self._buf, self._n
        b["t"][i], b["ref"][i], b["y"][i], b["amp"][i] = t0, ref_nodes, y_nodes, amp
        self._n += 1

    def _grow(self, shapes: dict[str, tuple[int, ...]]) -> None:
        """Buffers of twice the rows: a new array each, so views of the old ones stay as they were."""
        new = {k: np.empty((max(1024, 2 * self._n),) + s) for k, s in shapes.items()}
        if self._buf is not None:
            for k in new:
                new[k][: self._n] = self._buf[k][: self._n]
        self._buf = new

    def job(self, n: int, mom: MFMoments):  # noqa: ANN201 - () -> MFMoments
        """The instruments of the first n accepted windows as a function to call later, on any thread:
        it reads the intervals recorded so far (views; later intervals are not its business)."""
        if self._buf is None:
            raise ValueError("no intervals recorded yet")
        b = {k: v[: self._n] for k, v in self._buf.items()}
        first, t0, t1 = np.array(self.first[:n]), mom.t0[:n].copy(), mom.t1[:n].copy()
        freqs, dt, window, terms = self.freqs, self.dt, self.window, self.terms

        def run() -> MFMoments:
            node_t = b["t"][:, None] + dt * GAUSS_NODES[None, :]
            return instrument_moments(node_t, b["ref"], b["y"], first, freqs, window, terms, t0, t1, b["amp"])

        return run

    def keep(self, n: int, inst: MFMoments) -> None:
        """The instruments of the first n windows, computed by :meth:`job`, for :meth:`moments` to give."""
        self._cache = (int(n), inst)

    def moments(self, n: int, mom: MFMoments) -> MFMoments:
        """The instruments' moments of the first n accepted windows (``mom``: their measured moments)."""
        if self._cache is None or self._cache[0] != n:
            self._cache = (n, self.job(n, mom)())
        return self._cache[1]
