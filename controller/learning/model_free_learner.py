"""The model-free online learner of one game (``v_estimate = "model-free"``): no vehicle model.

It sees, per control tick, only the measured plant signals y, ẏ (positions or Euler angles and
their rates), the controller's own reference (y_r, ẏ_r, ÿ_r at the tick and inside it) and the
input that was applied over the last tick (at its Gauss nodes). From them it builds weak-form
windows (:mod:`controller.learning.model_free`), keeps those the calm-phase gate accepts
(:mod:`controller.learning.calm_gate`), removes the first-order measurement-noise terms estimated from the
samples (:mod:`controller.learning.sample_noise`) and runs policy iteration in bounded slices like the
paper's learner. The answer is the game of the plant it flies; nothing here knows F, G, the
vehicle file or the simulator.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from controller.frames import wrap_pi
from controller.games import Costs
from controller.learning import known_terms, unknown_input
from controller.learning.bases import P_to_critic_weights, PolynomialBasis, critic_weights_to_P, quadratic_basis
from controller.learning.calm_gate import CalmGate
from controller.learning.finite import all_finite
from controller.learning.instruments import InstrumentRecord, project
from controller.learning.irl import GAUSS_NODES, REGULAR, retime_nodes
from controller.learning.irl_kernels import accumulate_weak, interpolate
from controller.learning.learner import LearnerConfig, ModelFreeSettings, PolicyIterationLearner, Validation, excitation
from controller.learning.model_free import AxesLayout, Layout, MFMoments, NoiseBias, WeakWindow, noise_bias
from controller.learning.policy_iteration import Iteration, relative_residual
from controller.learning.sample_clock import SampleClock
from controller.learning.sample_noise import SampleNoise


@dataclass
class _Active:
    """Windows being accumulated (at most ``cap`` at once): their start tick and running integrals."""

    start: np.ndarray
    t0: np.ndarray
    crit: np.ndarray
    Sxx: np.ndarray
    Sux: np.ndarray
    Sx: np.ndarray
    Sxa: np.ndarray
    Sxv: np.ndarray
    wrapped: np.ndarray
    used: np.ndarray
    Sxs: np.ndarray  # (cap, n, q): the known signals' moments (q = 0: none)
    Sxt: np.ndarray  # (cap, n): ∫kξτ, τ [s] since the window began (the unknown input's trend)

    @staticmethod
    def empty(cap: int, nc: int, n: int, m: int, d: int, q: int = 0) -> "_Active":
        z = np.zeros
        return _Active(z(cap, dtype=np.int64), z(cap), z((cap, nc)), z((cap, n, n)), z((cap, m, n)), z((cap, n)),
                       z((cap, n, d)), z((cap, n, d)), z(cap, dtype=bool), z(cap, dtype=bool), z((cap, n, q)),
                       z((cap, n)))

    def open(self, slot: int, start: int, t0: float) -> None:
        self.start[slot], self.t0[slot], self.wrapped[slot], self.used[slot] = start, t0, False, True
        for a in (self.crit, self.Sxx, self.Sux, self.Sx, self.Sxa, self.Sxv, self.Sxs, self.Sxt):
            a[slot] = 0.0


def calm_gate(mf: ModelFreeSettings) -> CalmGate | None:
    """The calm-phase gate both games share, where the settings ask for one (``disturbance = "gate"``);
    None where the unknown input's blocks judge the windows instead (``"blocks"``)."""
    if mf.disturbance != "gate":
        return None
    return CalmGate(2, mf.calm_block_s, mf.calm_z, mf.calm_margin_s, mf.calm_min_blocks)


NOT_POSITIVE_DEFINITE = "critic not positive definite"
NO_STAGE_COST = "learned saddle point has no positive stage cost (η² too small for the data)"
#: validation failures that too few noisy data also produce: the model-free learner collects more and retries
DATA_SHORT = (NOT_POSITIVE_DEFINITE, NO_STAGE_COST)


def validate_model_free(it: Iteration, Xi: np.ndarray, C: np.ndarray, costs: Costs, basis: PolynomialBasis,
                        cfg: LearnerConfig, core: tuple[int, ...] | None = None) -> Validation:
    """Checks that need no model: finite weights; a positive-definite critic; a positive stage cost
    under the learned saddle point (Q + KᵀRK - η²LᵀL > 0); a small Bellman residual; enough excitation.

    The data verify the Bellman (Lyapunov) identity dV/dt = -ξᵀ(Q + KᵀRK - η²LᵀL)ξ along the plant
    for V = ξᵀPξ; with P > 0 and that cost > 0, V is a Lyapunov function of the learned closed loop,
    so the learned policy is stabilising on the plant that produced the data (no F, G needed).
    """
    w = np.concatenate([it.Wc, it.Wa.T.reshape(-1), it.Wd.T.reshape(-1)])
    if not np.all(np.isfinite(w)):
        return Validation(False, "weights not finite", float("nan"), float("nan"))
    exc = excitation(Xi, core)
    theta_res = it.residual
    P = critic_weights_to_P(basis, it.Wc)
    if np.min(np.linalg.eigvalsh(P)) <= 0:
        return Validation(False, NOT_POSITIVE_DEFINITE, theta_res, exc)
    K, L = it.K, it.L
    stage = costs.Q + K.T @ costs.R @ K - costs.eta2 * L.T @ L
    if np.min(np.linalg.eigvalsh(0.5 * (stage + stage.T))) <= 0:
        return Validation(False, NO_STAGE_COST, theta_res, exc)
    limit = cfg.model_free.max_residual
    if theta_res > limit:
        return Validation(False, f"Bellman residual {theta_res:.1%} above {limit:.1%}", theta_res, exc)
    if exc < cfg.min_excitation:
        return Validation(False, f"excitation {exc:.1e} below {cfg.min_excitation:.0e}", theta_res, exc)
    return Validation(True, "ok", theta_res, exc)


def split_uncertainty(layout, mom: MFMoments, K: np.ndarray, L: np.ndarray, costs: Costs, bias: NoiseBias,
                      P: np.ndarray, scales: np.ndarray | None = None, inst: MFMoments | None = None,
                      transform=None, usable: np.ndarray | None = None) -> float:  # noqa: ANN001 - transform:
    # (Ξ, C, Z, moments, slice) -> (Ξ, C, Z)
    """Half the relative distance between the P learned from the earlier and from the later part of
    the windows at the converged gains: a data-based estimate of how well the data determine P.

    The parts keep the time order, so measurement noise that is slow (an estimator's drift) or a
    disturbance the gate let through makes them disagree although each fits its own data well (no
    residual shows that). They hold equal shares of the exploration's energy (``scales``: each
    window's exploration multiple; equal halves of the windows when it never changed): after the
    exploration was raised, the weakly excited start would otherwise be weighed against the rest.
    ``inst``: the instruments' moments of the same windows (the halves are then solved by IV).
    ``transform``: what the learner does to its rows before solving (the unknown input's elimination),
    given the part's windows and their slice of all windows; ``usable``: each window's share of rows it
    keeps (0..1; the halves then hold equal shares of the rows used, not of the windows).
    """
    n = len(mom)
    if n < 20:
        return float("inf")
    k = n // 2
    weight = np.ones(n)
    if scales is not None and len(scales) == n and np.ptp(scales) > 0:
        weight = np.asarray(scales, dtype=float) ** 2
    if usable is not None and len(usable) == n:
        weight = weight * np.asarray(usable, dtype=float)
    if np.ptp(weight) > 0:
        energy = np.cumsum(weight)
        k = int(np.clip(np.searchsorted(energy, 0.5 * energy[-1]), 10, n - 10))
    Ps = []
    for sl in (slice(None, k), slice(k, None)):
        Xi, C = layout.rows(mom[sl], K, L, costs, bias)
        Z = None if inst is None else layout.rows(inst[sl], K, L, costs, None)[0]
        if transform is not None:
            Xi, C, Z = transform(Xi, C, Z, mom[sl], sl)
        if Z is not None:
            Xi, C = project(Z, Xi, C)
        cs = np.sqrt(np.mean(Xi * Xi, axis=0))
        cs = np.where(cs > 1e-12 * max(float(cs.max()), 1e-300), cs, 1.0)
        w = np.linalg.lstsq(Xi / cs, C, rcond=1e-12)[0] / cs
        Ps.append(layout.gains(w, costs)[0])
    return float(0.5 * np.linalg.norm(Ps[0] - Ps[1]) / np.linalg.norm(P))


@dataclass(frozen=True)
class _Critic:
    """What :meth:`Iteration.P` needs of a bases object."""

    critic: PolynomialBasis


class ModelFreeLearner(PolicyIterationLearner):
    """Model-free off-policy IRL for one game (ξ = [y - y_r; ẏ - ẏ_r], dims n = 2d, m = d).

    ``ingest(t, y, yd, u_nodes, ref, ref_nodes)`` once per control tick: y, ẏ (d,) measured at t;
    u_nodes (G, m): the input applied over the tick that ended at t, at its Gauss nodes (None at the
    first tick); ref (2, d): y_r, ẏ_r at t; ref_nodes (G, 3, d): y_r, ẏ_r, ÿ_r inside the coming tick.
    ``wrap``: components of y that are angles. ``gate``: a shared :class:`CalmGate` (``gate_index``
    is this game's slot) or None to use every window. ``probe_freqs`` [rad/s]: the frequencies of the
    exploration the game is flown with, and of any other probe the controller injects (needed by ``estimator = "iv"``):
    an array, or a list of arrays, one per probe, whose amplitude multiples the controller then sets in
    ``probe_scale`` before each ``ingest``. ``terms``: known signals of the plant's nonlinearity whose
    coefficients are learned as nuisances (controller/learning/known_terms.py; "none" by default).
    """

    retry_unsettled = True

    def __init__(self, name: str, costs: Costs, K0: np.ndarray, cfg: LearnerConfig | None = None, dt: float = 0.01,
                 wrap: tuple[int, ...] = (), gate: CalmGate | None = None, gate_index: int = 0,
                 probe_freqs: np.ndarray | None = None, terms: str = "none") -> None:
        self.name = name
        self.costs = costs
        self.cfg = cfg or LearnerConfig(v_estimate="model-free")
        mf = self.cfg.model_free
        self.dt = float(dt)
        self.wrap = tuple(wrap)
        m, n = costs.R.shape[0], costs.Q.shape[0]
        if n != 2 * m:
            raise ValueError(f"the model-free learner needs ξ = [y - y_r; ẏ - ẏ_r] (n = 2m), got n = {n}, m = {m}")
        self.basis = quadratic_basis(n)
        #: "auto": the learner starts without known terms and takes them if the data ask for them (the
        #: controller's input-lag fit decides, controller/learning/input_lag.py; then discard_data(..., terms=...))
        self.terms = "none" if terms == known_terms.AUTO else terms
        q = known_terms.count(self.terms)
        if mf.structure == "full":
            if q:
                raise ValueError("known terms need structure = 'axes' (one game per axis)")
            self.layout: Layout | AxesLayout = Layout(self.basis, m)
        elif mf.structure == "axes":
            self.layout = AxesLayout(m, q, known_terms.columns(self.terms))
        else:
            raise ValueError(f"model-free structure must be 'axes' or 'full', got {mf.structure!r}")
        self.window = WeakWindow(mf.window_ticks, self.dt)
        if mf.hop_ticks < 1 or mf.hop_ticks > mf.window_ticks:
            raise ValueError(f"hop_ticks must be in 1..window_ticks, got {mf.hop_ticks}")
        self._Wk, self._Wd = self.window.k, self.window.kd
        self._terms = np.array(self.basis.terms, dtype=np.int64)
        self._wmask = np.zeros(m, dtype=np.int64)
        self._wmask[list(self.wrap)] = 1
        cap = -(-mf.window_ticks // mf.hop_ticks) + 1
        self._act = _Active.empty(cap, self.basis.size, n, m, m, q)
        self._xi = np.zeros((len(GAUSS_NODES), n))
        self.gate = gate
        self.gate_index = gate_index
        self.gate_scale = 1.0  # the exploration's multiple now: the gate sees the error divided by it
        self.noise = SampleNoise(n, m, wrap=self.wrap)
        self._parts: list[MFMoments] = []  # accepted windows
        self._pending: list[tuple[MFMoments, float]] = []  # complete windows (and gate_scale) awaiting the gate
        self._scales: list[float] = []  # the exploration's multiple each accepted window was flown with
        self._moments: MFMoments | None = None
        self._n_stacked = 0
        self._prev: tuple | None = None  # (t, y, yd, ref_nodes) of the previous tick
        # samples every dt whose stamps carry jitter: judged against the clock, not the previous stamp
        self._clock = SampleClock(self.dt)
        self._run_tick = 0  # ticks since the current run of regular samples began
        self._opened_at: float | None = None  # [s] when the last window opened (stamped sampling)
        # the stamps are the instants the samples were taken (a real autopilot's estimator): windows by
        # time from irregular samples; False: samples every dt, a stamp's error is jitter (our SITL)
        self._stamped = False
        self.max_interval = self.cfg.max_interval
        self.dropped_windows = 0  # windows discarded (irregular sampling, angle error at ±π, bad samples)
        self.rejected_samples = 0  # ticks refused because an input was not finite
        self.gated_windows = 0  # complete windows the calm-phase gate refused
        self.bridged_samples = 0  # lost samples integrated over instead of dropping every open window
        self.own_input_rows = 0  # rows whose block has an unknown input of its own (last set of windows judged)
        self.outlier_rows = 0  # rows left out: not even an input of their block's own explains them
        self._blocks: tuple | None = None  # (windows' key, each row's block code) of the last set of windows
        self.restarts: list[str] = []  # why the data were started afresh (discard_data)
        self.discarded_history: list[Iteration] = []  # the iterations on data a restart dropped, in order
        self._init_iteration(K0)
        self.max_retries = mf.max_retries
        if mf.estimator not in ("ls", "iv"):
            raise ValueError(f"model-free estimator must be 'ls' or 'iv' ('iv-position' is the controller's: IV for "
                             f"the position game only), got {mf.estimator!r}")
        self.iv = mf.estimator == "iv"
        if self.iv and q:
            raise ValueError("the 'iv' estimator has no instruments for known terms; use estimator = 'ls' with them")
        self.record: InstrumentRecord | None = None  # IV: what the instruments are built from
        if self.iv:
            groups = [np.asarray(f, dtype=float).ravel() for f in
                      (probe_freqs if isinstance(probe_freqs, (list, tuple)) else [] if probe_freqs is None else [probe_freqs])]
            if not groups or not all(len(f) and np.all(np.isfinite(f)) for f in groups):
                raise ValueError("the 'iv' estimator needs the frequencies of the exploration the game is flown "
                                 "with (probe_freqs); give them, or use estimator = 'ls'")
            self.record = InstrumentRecord(groups, self.dt, self.window, self._terms)
            self.probe_freqs = self.record.freqs
            # each probe's amplitude multiple now (the controller raises and fades its explorations): the
            # response scales with it, and so does the first stage's column of each tone
            self.probe_scale = np.ones(len(groups))
            self._scale_prev = self.probe_scale.copy()
            self._act_first = np.zeros(cap, dtype=np.int64)  # the first interval of each open window
        self._plain: tuple[np.ndarray, np.ndarray] | None = None  # IV: the last rows, unprojected
        self._frozen: int | None = None  # the windows this attempt's iterations use (set as it begins)
        if not mf.instrument_lead_s >= 0:
            raise ValueError(f"instrument_lead_s must be >= 0 s, got {mf.instrument_lead_s}")
        self._samples = 0  # samples ingested (the clock the instruments' due tick is counted on)
        self._inst_job: tuple | None = None  # IV: (windows, due sample, future) of the coming attempt's instruments
        self._worker: ThreadPoolExecutor | None = None
        self._offline = False  # run_to_completion: no samples come, so nothing is computed ahead
        self.instrument_jobs: list[tuple[int, float]] = []  # IV: (windows, wall seconds) of each computation

    @property
    def stamped(self) -> bool:
        """Windows by the samples' stamps (irregular sampling) instead of by ticks."""
        return self._stamped

    @stamped.setter
    def stamped(self, value: bool) -> None:
        if value and self.iv:
            raise ValueError("the 'iv' estimator takes regularly sampled data only (not yet the stamped samples of a "
                             "real autopilot); use estimator = 'ls' there")
        self._stamped = bool(value)

    # ------------------------------------------------------------------ PolicyIterationLearner
    @property
    def windows(self) -> int:
        return len(self._parts)

    @property
    def min_windows(self) -> int:
        return self.cfg.model_free.min_windows

    @property
    def n_weights(self) -> int:
        return self.layout.size

    @property
    def core_weights(self) -> tuple[int, ...]:
        """W_c and M are the game; N and b are nuisance unknowns."""
        return self.layout.core

    def bias(self) -> NoiseBias:
        """The first-order noise terms of one window, from the samples so far (zero if switched off)."""
        if not self.cfg.model_free.noise_correction:
            return NoiseBias.zero(2 * self.layout.m, self.layout.m)
        return noise_bias(self.noise.sigma, self.noise.c_un, self.window)

    def _rows(self, K: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # one noise estimate per iteration, taken when its rows are built: the same rows for every slice
        if not self.iv:
            # the windows held when this attempt began, for all its iterations: with new windows in each, the
            # answer moved with them and the steps did not settle (known terms' many nuisance columns; a
            # disturbance window arriving mid-attempt whose blocks are judged anew: the rigid body's position
            # game took 9 iterations to 59.8 s where it takes 4 to 50.7 s)
            mom = self.moments()[:self._frozen]
            Xi, C = self.layout.rows(mom, K, L, self.costs, self.bias())
            return self._transform(Xi, C, None, mom)[:2]
        # IV: the windows held when this attempt began, for all its iterations (the instruments' first
        # stage is refitted whenever the data change, and its noise would keep the steps from settling)
        n = self._frozen
        mom = self.moments()[:n]
        Xi, C = self.layout.rows(mom, K, L, self.costs, self.bias())
        Z = self.layout.rows(self.instruments(n), K, L, self.costs, None)[0]
        Xi, C, Z = self._transform(Xi, C, Z, mom)
        self._plain = (Xi, C)
        return project(Z, Xi, C)

    def _transform(self, Xi: np.ndarray, C: np.ndarray, Z: np.ndarray | None, mom: MFMoments,
                   code: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The rows as the unknown input's blocks say (``disturbance = "blocks"``; controller/learning/unknown_input.py):
        a block with an input of its own has it eliminated, a block that not even that explains is left
        out; the instruments' rows Z are transformed alike. As they are otherwise. ``code``: what each row's
        block is (None: as :meth:`blocks_of` finds in these windows)."""
        mf = self.cfg.model_free
        if mf.disturbance != "blocks":
            return Xi, C, Z
        if code is None:
            code = self.blocks_of(mom)
        return unknown_input.eliminate(Xi, C, Z, mom, self.layout, mf.input_block_s, mf.input_trend, code)

    def blocks_of(self, mom: MFMoments) -> np.ndarray:
        """What each block of windows ``mom`` is for the unknown input, per row (window-major; shared,
        own input or left out: :func:`controller.learning.unknown_input.classify`). Judged once per set of windows,
        on the rows of the behaviour gain (a block's equations fail for every target gain alike), so every
        iteration and both halves of the check treat the same blocks the same way."""
        key = (len(mom), float(mom.t0[0]), float(mom.t1[-1]))
        if self._blocks is None or self._blocks[0] != key:
            mf = self.cfg.model_free
            Xi, C = self.layout.rows(mom, self._K_start, np.zeros_like(self._K_start), self.costs, self.bias())
            code = unknown_input.classify_windows(Xi, C, mom, self.layout, mf.input_block_s, mf.input_trend,
                                                  mf.outlier_z)
            self._blocks = (key, code)
            self.own_input_rows = int(np.count_nonzero(code == unknown_input.OWN))
            self.outlier_rows = int(np.count_nonzero(code == unknown_input.LEFT_OUT))
        return self._blocks[1]

    def _part_transform(self, n: int):  # noqa: ANN202
        """The transform of a part of the first n windows (the halves check): each row's block as all n
        windows judge it, for the part's windows (rows are window-major)."""
        if self.cfg.model_free.disturbance != "blocks":
            return None
        code = self.blocks_of(self.moments()[:n])
        per = len(code) // n

        def part(Xi: np.ndarray, C: np.ndarray, Z: np.ndarray | None, m: MFMoments, sl: slice):  # noqa: ANN202
            lo, hi, _ = sl.indices(n)
            return self._transform(Xi, C, Z, m, code[lo * per:hi * per])

        return part

    def _usable(self, n: int) -> np.ndarray | None:
        """Each of the first n windows' share of rows not left out by the unknown input's blocks (None
        without them)."""
        if self.cfg.model_free.disturbance != "blocks":
            return None
        code = self.blocks_of(self.moments()[:n])
        return np.mean((code != unknown_input.LEFT_OUT).reshape(n, -1), axis=1)

    def _work(self) -> Iteration | None:
        if (self.iv and self._solver is None and self._attempt_iterations == 0
                and self.windows >= max(self.min_windows, self._next_try) and not self._instruments_ready()):
            return None
        return super()._work()

    def _instruments_ready(self) -> bool:
        """IV: the coming attempt's instruments, of the windows held now, are computed on a worker thread;
        the attempt starts ``instrument_lead_s`` of samples later (waiting there if they are not done),
        so the control loop goes on meanwhile and a lockstep flight stays deterministic."""
        if self._inst_job is None:
            n = self.windows
            job = self._timed(n, self.record.job(n, self.moments()))
            lead = 0 if self._offline else int(round(self.cfg.model_free.instrument_lead_s / self.dt))
            if lead == 0:
                self.record.keep(n, job())
                self._frozen = n
                return True
            if self._worker is None:
                self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"instruments-{self.name}")
            self._inst_job = (n, self._samples + lead, self._worker.submit(job))
            self.waiting = f"computing the instruments of {n} windows"
            return False
        n, due, future = self._inst_job
        if self._samples < due and not self._offline:
            return False
        self.record.keep(n, future.result())
        self._inst_job = None
        self._frozen = n
        return True

    def _timed(self, n: int, job):  # noqa: ANN001, ANN202
        def run() -> MFMoments:
            t0 = time.perf_counter()
            out = job()
            self.instrument_jobs.append((n, time.perf_counter() - t0))
            return out

        return run

    def run_to_completion(self) -> None:
        self._offline = True
        try:
            super().run_to_completion()
        finally:
            self._offline = False

    def close(self) -> None:
        """Stop the instruments' worker thread (it ends with the process anyway)."""
        if self._worker is not None:
            self._worker.shutdown(wait=False, cancel_futures=True)
            self._worker = None

    def _start_iteration(self) -> None:
        if self.iv and self._frozen is None:
            self._frozen = self.windows
        elif not self.iv and (self._frozen is None or self._attempt_iterations == 0):
            self._frozen = self.windows  # an attempt's iterations share its data
        super()._start_iteration()
        self._n_used = self._frozen

    def instruments(self, n: int | None = None) -> MFMoments:
        """The instruments' moments of the first n accepted windows (all by default; ``estimator = "iv"``):
        the windows built from the first stage's prediction of ξ and u, fitted on those windows."""
        return self.record.moments(len(self._parts) if n is None else int(n), self.moments())

    def _iteration(self, j: int, w: np.ndarray, step: float, residual: float, windows: int) -> Iteration:
        if self.iv:  # the projected rows fit exactly at the IV answer: report the residual of the measured rows
            residual = relative_residual(*self._plain, w)
        P, K, L = self.layout.gains(w, self.costs)
        Wc = P_to_critic_weights(self.basis, P)
        return Iteration(j, Wc, -K.T, L.T.copy(), step, residual, windows,
                         extra={k: v.copy() for k, v in self.layout.nuisance(w).items()})

    def _column_scales(self, Xi: np.ndarray) -> np.ndarray:
        """Each column to unit RMS: the critic's, M's, N's and b's columns differ by orders of magnitude,
        and R3F2's prior P₀ = p0 I should weigh every unknown alike (an unexcited column keeps scale 1)."""
        rms = np.sqrt(np.mean(Xi * Xi, axis=0))
        return np.where(rms > 1e-12 * max(float(rms.max()), 1e-300), rms, 1.0)

    def _validate(self, it: Iteration, Xi: np.ndarray, C: np.ndarray) -> Validation:
        v = validate_model_free(it, Xi, C, self.costs, self.basis, self.cfg, self.layout.core)
        if not v.ok:
            if v.reason in DATA_SHORT:  # noisy data too few to hold the game: more of them may, from K₀ again
                v.retry = v.restart = True
            return v
        mom = self.moments()[: it.windows]
        u = split_uncertainty(self.layout, mom, it.K, it.L, self.costs, self.bias(), it.P(_Critic(self.basis)),
                              np.array(self._scales[: it.windows]), self.instruments(it.windows) if self.iv else None,
                              self._part_transform(it.windows), self._usable(it.windows))
        v.uncertainty = u
        limit = self.cfg.model_free.max_uncertainty
        if not u <= limit:
            return Validation(False, f"the two halves of the data give P {2 * u:.1%} apart (limit {2 * limit:.1%}): "
                              "not determined yet", v.residual, v.excitation, retry=True, uncertainty=u)
        return v

    def residual_at_theta(self, theta: np.ndarray, K: np.ndarray, L: np.ndarray) -> float:
        """Relative Bellman residual of θ with target gains (K, L) on all accepted windows (e.g. the
        exact solution of the plant flown, for evaluation)."""
        Xi, C = self.layout.rows(self.moments(), K, L, self.costs, self.bias())
        return relative_residual(Xi, C, theta)

    def learn_again(self, cfg: LearnerConfig) -> None:
        """Policy iteration from the start gain again, on the windows held, with other settings (the
        window and gate settings must stay; e.g. the other estimator, for an offline comparison; "iv"
        only if this learner kept the instruments' data, i.e. was built with it)."""
        mf = cfg.model_free
        if mf.estimator == "iv" and self.record is None:
            raise ValueError("this learner kept no data for the instruments: build it with estimator = 'iv'")
        self.cfg = cfg
        self.iv = mf.estimator == "iv"
        self._frozen = None
        self._inst_job = None  # a flight's computation still under way is not this attempt's
        self._init_iteration(self._K_start)
        self.max_retries = mf.max_retries

    def discard_data(self, why: str, terms: str | None = None) -> None:
        """Start the data afresh (e.g. its input is now seen through the actuator's lag): every window,
        open, pending or accepted, the noise statistics and the instruments' record are dropped, and policy
        iteration starts again from the behaviour gain; the calm gate and the sample clock go on. ``terms``:
        the known signals the new data carry (controller/learning/known_terms.py; None: as before)."""
        self._restart()  # the open windows, as after a gap
        self.dropped_windows += len(self._pending) + len(self._parts)
        self._parts, self._pending, self._scales = [], [], []
        self._moments, self._n_stacked = None, 0
        self.noise = SampleNoise(2 * self.layout.m, self.layout.m, wrap=self.wrap)  # its sums too
        if self.iv:
            self.record = self.record.fresh()
            self._inst_job = None
        self._frozen = None
        retries = self.max_retries
        self.discarded_history += self.history  # what was iterated on the data now dropped (logged, replayed)
        if terms is not None and terms != self.terms:
            self._use_terms(terms)
        self._init_iteration(self._K_start)
        self.max_retries = retries
        self.restarts.append(why)

    def _use_terms(self, terms: str) -> None:
        """Carry these known signals from now on (no windows held: called by :meth:`discard_data`)."""
        q = known_terms.count(terms)
        if q and (not isinstance(self.layout, AxesLayout) or self.iv):
            raise ValueError("known terms need structure = 'axes' and estimator = 'ls'")
        self.terms = terms
        self.layout = AxesLayout(self.layout.m, q, known_terms.columns(terms))
        m = self.layout.m
        self._act = _Active.empty(len(self._act.start), self.basis.size, 2 * m, m, m, q)
        self._w_prev = np.zeros(self.n_weights)

    # ------------------------------------------------------------------ data
    def moments(self) -> MFMoments:
        """All accepted windows, stacked (cached)."""
        if self._moments is None or self._n_stacked != len(self._parts):
            self._moments = MFMoments.concat(self._parts)
            self._n_stacked = len(self._parts)
        return self._moments

    def _restart(self) -> None:
        """A gap or a bad sample: every open window is dropped (counted), the next sample starts afresh."""
        self.dropped_windows += int(np.count_nonzero(self._act.used))
        self._act.used[:] = False
        self._prev = None
        self._run_tick = 0
        self.noise.reset()

    def ingest(self, t: float, y: np.ndarray, yd: np.ndarray, u_nodes: np.ndarray | None, ref: np.ndarray,
               ref_nodes: np.ndarray) -> None:
        """One tick (see the class docstring)."""
        self._samples += 1
        y = np.asarray(y, dtype=float)
        yd = np.asarray(yd, dtype=float)
        ref = np.asarray(ref, dtype=float)
        ref_nodes = np.asarray(ref_nodes, dtype=float)
        finite = all_finite(t, y, yd, ref, ref_nodes, *(() if u_nodes is None else (u_nodes,)))
        if not finite:
            # a sample that is not finite would poison every moment after it: refuse it and restart
            self.rejected_samples += 1
            self._restart()
            return
        e = y - ref[0]
        for i in self.wrap:
            e[i] = wrap_pi(e[i])
        if self.gate is not None:
            self.gate.observe(self.gate_index, float(t), e / self.gate_scale)
        prev = self._prev
        steps = None if self.stamped else self._clock.periods(float(t))
        if prev is not None:
            h = t - prev[0]
            if self.stamped:
                if u_nodes is None or not 0.0 < h <= self.max_interval:
                    self._restart()  # a gap longer than a slow vehicle's period, or a repeated stamp
                else:
                    refn = prev[3] if abs(h - self.dt) <= REGULAR else retime_nodes(prev[4], prev[3], self.dt, h)
                    self._interval(h, (*prev[:3], refn), y, yd, np.asarray(u_nodes, dtype=float))
                    self.noise.add(np.concatenate([y, yd]), np.mean(u_nodes, axis=0))
            elif (u_nodes is not None and self.cfg.model_free.bridge_lost and steps == 2):
                # one sample lost: the windows integrate over the double interval (the input was held
                # over it, the reference is retimed to its nodes) instead of being dropped
                refn = retime_nodes(prev[4], prev[3], self.dt, 2 * self.dt)
                # the instruments keep regular intervals: the reference at the nodes of each half
                halves = (prev[3], retime_nodes(prev[4], prev[3], self.dt, self.dt, start=self.dt)) if self.iv else ()
                self._interval(2 * self.dt, (*prev[:3], refn), y, yd, np.asarray(u_nodes, dtype=float), ticks=2,
                               halves=halves)
                self.noise.reset()  # second differences assume the regular period
                self.noise.add(np.concatenate([y, yd]), None)
                self.bridged_samples += 1
            elif u_nodes is None or steps != 1:
                # a lost, repeated or off-clock sample: the windows assume the nominal period
                self._restart()
            else:
                # a timestamp a little off is jitter in the stamp, not in the sampling: the nominal
                # period is the better estimate of the interval (an estimator samples on its clock)
                self._interval(self.dt, prev, y, yd, np.asarray(u_nodes, dtype=float))
                self.noise.add(np.concatenate([y, yd]), np.mean(u_nodes, axis=0))
        if self._prev is None:
            self.noise.add(np.concatenate([y, yd]), None)
        if self.wrap and np.any(np.abs(e[list(self.wrap)]) > 3.0):
            self._act.wrapped[self._act.used] = True  # the angle error is near ±π: V is not periodic there
        self._open_window(float(t))
        self._prev = (float(t), y.copy(), yd.copy(), ref_nodes.copy(), ref.copy())
        if self.iv:
            self._scale_prev = np.array(self.probe_scale, dtype=float)  # the probes over the coming interval
        self._decide()

    def _open_window(self, t: float) -> None:
        mf = self.cfg.model_free
        if self.stamped:  # by time: every hop_ticks periods (the same ticks when they are regular)
            if self._prev is None or self._opened_at is None or t - self._opened_at >= (mf.hop_ticks - 0.5) * self.dt:
                free = np.flatnonzero(~self._act.used)
                if len(free):
                    self._act.open(int(free[0]), self._run_tick, t)
                    self._opened_at = t
            return
        if self._run_tick % mf.hop_ticks == 0:
            free = np.flatnonzero(~self._act.used)
            self._act.open(int(free[0]), self._run_tick, t)
            if self.iv:
                self._act_first[free[0]] = self.record.intervals  # the interval that comes next

    def _interval(self, h: float, prev: tuple, y: np.ndarray, yd: np.ndarray, u_nodes: np.ndarray,
                  ticks: int = 1, halves: tuple[np.ndarray, ...] = ()) -> None:
        _, y0, yd0, refn = prev[:4]
        interpolate(h, y0, yd0, y, yd, refn, self._wmask, GAUSS_NODES, self._xi)
        a = self._act
        idx = np.flatnonzero(a.used)
        local = self._run_tick - a.start[idx]
        M = self.cfg.model_free.window_ticks
        if self.stamped:
            # the test function at the nodes' own times since each window began (zero after T), and a
            # window is complete at the first sample at or after T
            tau0 = prev[0] - a.t0[idx]
            Wk, Wd = self.window.weights_at(tau0, h)
            local_t = np.arange(len(idx), dtype=np.int64)
            accumulate_weak(self._xi, u_nodes, refn, idx, local_t, Wk, Wd, self._terms,
                            a.crit, a.Sxx, a.Sux, a.Sx, a.Sxa, a.Sxv)
            self._add_terms(idx, Wk, refn, u_nodes)
            self._add_trend(idx, Wk, tau0, h)
            done = idx[tau0 + h >= self.window.T - REGULAR]
        elif ticks > 1:
            # an interval of several periods (a lost sample): the test function at its own nodes
            Wk, Wd = self.window.weights_at(local * self.dt, h)
            accumulate_weak(self._xi, u_nodes, refn, idx, np.arange(len(idx), dtype=np.int64), Wk, Wd, self._terms,
                            a.crit, a.Sxx, a.Sux, a.Sx, a.Sxa, a.Sxv)
            self._add_terms(idx, Wk, refn, u_nodes)
            self._add_trend(idx, Wk, local * self.dt, h)
            # a window that ends inside the interval is dropped: k' does not vanish at T, and Gauss
            # nodes over that kink would mis-integrate it
            over = idx[local + ticks > M]
            a.used[over] = False
            self.dropped_windows += len(over)
            done = idx[local + ticks == M]
            if self.iv:  # the instruments' record stays regular: one entry per period, ξ interpolated at its nodes
                xi = np.empty_like(self._xi)
                for q, ref_q in enumerate(halves):
                    interpolate(h, y0, yd0, y, yd, ref_q, self._wmask, (q + GAUSS_NODES) / ticks, xi)
                    self.record.add(prev[0] + q * self.dt, ref_q, np.concatenate([xi, u_nodes], axis=1),
                                    self._scale_prev)
        else:
            accumulate_weak(self._xi, u_nodes, refn, idx, local, self._Wk, self._Wd, self._terms,
                            a.crit, a.Sxx, a.Sux, a.Sx, a.Sxa, a.Sxv)
            self._add_terms(idx, self._Wk[local], refn, u_nodes)
            self._add_trend(idx, self._Wk[local], local * self.dt, h)
            done = idx[local == M - 1]
            if self.iv:  # the interval for the instruments: its reference, and the first stage's samples
                self.record.add(prev[0], refn, np.concatenate([self._xi, u_nodes], axis=1), self._scale_prev)
        self._run_tick += ticks
        for slot in done:
            a.used[slot] = False
            if a.wrapped[slot]:
                self.dropped_windows += 1
                continue
            w = MFMoments(a.crit[slot][None].copy(), a.Sxx[slot][None].copy(), a.Sux[slot][None].copy(),
                          a.Sx[slot][None].copy(), a.Sxa[slot][None].copy(), a.Sxv[slot][None].copy(),
                          np.array([a.t0[slot]]), np.array([prev[0] + h]),
                          a.Sxs[slot][None].copy() if self.layout_q else None,
                          a.Sxt[slot][None].copy() if self._trend else None)
            self._pending.append((w, self.gate_scale, int(self._act_first[slot]) if self.iv else 0))

    @property
    def layout_q(self) -> int:
        """How many known signals the regression carries (0: none)."""
        return getattr(self.layout, "q", 0)

    def _add_terms(self, idx: np.ndarray, Wk: np.ndarray, refn: np.ndarray, u_nodes: np.ndarray) -> None:
        """The known signals' moments ∫k ξ sᵀ of this interval into the open windows idx (weights Wk (nw, G)):
        s from the measured angles and rates at the nodes (ξ plus the reference there) and the input."""
        if not self.layout_q:
            return
        d = self.layout.m
        y, yd = self._xi[:, :d] + refn[:, 0, :], self._xi[:, d:] + refn[:, 1, :]
        sig = known_terms.signals(self.terms, y, yd, u_nodes)  # (G, q)
        self._act.Sxs[idx] += np.einsum("wg,gn,gq->wnq", Wk, self._xi, sig)

    @property
    def _trend(self) -> bool:
        """Whether the windows carry ∫kξτ (the slowly varying unknown input's trend in each block)."""
        mf = self.cfg.model_free
        return mf.disturbance == "blocks" and mf.input_trend

    def _add_trend(self, idx: np.ndarray, Wk: np.ndarray, tau0: np.ndarray, h: float) -> None:
        """∫kξτ of this interval into the open windows idx: weights Wk (nw, G), the interval starting
        tau0 (nw,) [s] into each window, h [s] long."""
        if self._trend:
            tau = np.asarray(tau0, dtype=float)[:, None] + h * GAUSS_NODES[None, :]
            self._act.Sxt[idx] += (Wk * tau) @ self._xi

    def _decide(self) -> None:
        """Move complete windows the gate has judged: accepted ones into the data, the others counted."""
        while self._pending:
            w, scale, first = self._pending[0]
            verdict = True if self.gate is None else self.gate.verdict(float(w.t0[0]), float(w.t1[0]))
            if verdict is None:
                return
            self._pending.pop(0)
            if verdict:
                self._parts.append(w)
                self._scales.append(scale)
                if self.iv:
                    self.record.first.append(first)
            else:
                self.gated_windows += 1

    def describe(self) -> str:
        text = super().describe()
        if self.gated_windows and self.status.name == "COLLECTING":
            text = text[:-1] + f"; {self.gated_windows} windows not calm)"
        return text
