"""The online learner of one game: ingest ticks, build windows, run policy iteration in small
steps between ticks, validate, and only then hand over the learned gain.

Work per control tick is bounded (``rows_per_tick`` solver updates), so learning never blocks the
tick, and it is deterministic: the same telemetry gives the same weights (replay relies on it).
Iteration j uses the windows that existed when it started (``Iteration.windows`` of them, in
arrival order), so a log can say exactly which data each iteration saw.

:class:`PolicyIterationLearner` holds what every learner shares (the solver in slices, convergence,
validation, status); :class:`OnlineLearner` is the paper's learner with the lumped disturbance
estimated through the nominal model (``v_estimate = "nominal"``); the model-free learner is
:class:`controller.learning.model_free_learner.ModelFreeLearner`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from controller.frames import wrap_pi
from controller.games import Costs, Game
from controller.learning.bases import critic_weights_to_P
from controller.learning.calm_gate import CalmGate
from controller.learning.finite import all_finite
from controller.learning.irl import GAUSS_NODES, GAUSS_WEIGHTS, REGULAR, Bases, WindowMoments, bellman_rows, retime_nodes, unpack_weights
from controller.learning.irl_kernels import accumulate_interval
from controller.learning.policy_iteration import Iteration, relative_residual
from controller.learning.solvers import R3F2, Solver, make_solver

V_ESTIMATES = ("nominal", "model-free")


class LearnerStatus(Enum):
    """What the learner is doing; the value is the sentence a user reads."""

    COLLECTING = "collecting data"
    ITERATING = "policy iteration running"
    LEARNED = "learned policy validated and in use"
    NOT_CONVERGED = "did not converge: behaviour policy kept"
    REJECTED = "learned weights rejected: behaviour policy kept"
    DISABLED = "not learned: the autopilot closes this loop"
    REVERTED = "learned policy misbehaved in flight: behaviour policy restored"


@dataclass(frozen=True)
class ModelFreeSettings:
    """What only the model-free learner uses (see :mod:`controller.learning.model_free_learner`)."""

    structure: str = "axes"  # "axes": one 2-state game per axis; "full": the paper's 21-term critic
    window_ticks: int = 100  # weak-form window T = window_ticks * dt (1 s)
    hop_ticks: int = 10  # a new window starts every hop_ticks (windows overlap)
    min_windows: int = 200  # accepted windows before the first iteration (20 s of windows at hop 0.1 s)
    noise_correction: bool = True  # remove the first-order measurement-noise terms (Σ from Δ² of samples)
    calm_block_s: float = 2.0  # [s] blocks of the calm-phase gate
    calm_z: float = 3.0  # a block whose mean error is beyond this many robust σ is not calm
    calm_margin_s: float = 6.0  # [s] windows this close to a block that is not calm are not used
    calm_min_blocks: int = 10  # blocks seen before the gate decides anything
    #: what is done about an external disturbance that comes and goes (controller/learning/unknown_input.py):
    #: "blocks": an unknown input of its own in every block of input_block_s, eliminated, and the windows
    #: it does not explain (a jump inside them) left out; "gate": only calm windows are used (calm_gate.py)
    disturbance: str = "blocks"
    input_block_s: float = 2.0  # [s] blocks over which the unknown input is taken as constant (or linear)
    input_trend: bool = True  # and with a trend of its own in each block: c(t) = c₀ + c₁(t - t_block)
    outlier_z: float = 5.0  # rows whose residual is beyond this many robust σ are left out ("blocks")
    max_residual: float = 0.2  # validation: relative Bellman residual
    max_uncertainty: float = 0.02  # validation: P as learned from either half of the data within this of P
    max_retries: int = 3  # collect half as much data again, this often, while the halves disagree
    explore_boost: float = 1.0  # and multiply the game's exploration by this at each retry (1: off; see docs/model-free.md)
    max_explore_scale: float = 4.0  # up to this multiple of the configured exploration
    bridge_lost: bool = False  # one lost sample: integrate over the double interval instead of dropping the windows
    #: [s] of samples between asking for an attempt's instruments and starting it ("iv"): they are computed on a
    #: thread meanwhile (seconds on a long flight), and the attempt starts on that tick whatever the machine,
    #: waiting there if they are not done yet (0: computed at once, on the control thread)
    instrument_lead_s: float = 5.0
    #: find the actuator's first-order lag from the data (controller/learning/input_lag.py) and feed the learner the
    #: command filtered by it; the data so far are dropped once a lag > 0 is found (False: the command as is)
    input_lag: bool = True
    #: known signals of the attitude game's nonlinearity whose coefficients are learned as nuisances
    #: (controller/learning/known_terms.py): "auto" (every term of a rigid body's Euler-angle dynamics, "euler-exact",
    #: if the input-lag fit finds that they explain most of what a linear fit leaves; needs input_lag),
    #: "none", "euler-exact" (a rigid body flown in Euler angles) or "euler-rigid" (eight leading products)
    attitude_terms: str = "auto"
    estimator: str = "ls"  # "ls": least squares on the rows; "iv": instrumental variables from the probe
    #   and the reference (removes the bias of slow sensor noise; see controller/learning/instruments.py);
    #   "iv-position": the controller's, IV for the position game and least squares for the attitude game

    def __post_init__(self) -> None:
        if self.disturbance not in ("blocks", "gate"):
            raise ValueError(f"model-free disturbance must be 'blocks' or 'gate', got {self.disturbance!r}")
        if not self.input_block_s > 0 or not self.outlier_z > 0:
            raise ValueError(f"model-free input_block_s and outlier_z must be > 0, got {self.input_block_s}, "
                             f"{self.outlier_z}")
        CalmGate(2, self.calm_block_s, self.calm_z, self.calm_margin_s, self.calm_min_blocks)  # its rules, checked


@dataclass(frozen=True)
class LearnerConfig:
    """Learning settings of one game (SPEC §6: T = 0.1 s windows at 100 Hz)."""

    v_estimate: str = "nominal"  # "nominal": v from the vehicle model (the paper's tables); "model-free"
    solver: str = "r3f2"
    rho: float = 1.0  # R3F2 forgetting factor
    p0: float = 1e10  # R3F2 prior covariance P₀ = p0 I, for rows scaled to unit mean norm
    gd_alpha: float = 0.5  # GD-RL step
    window_ticks: int = 10  # samples per integration window (T = window_ticks * dt)
    dt: float = 0.01  # [s] the control period the windows assume
    max_interval: float = 0.06  # [s] the longest gap between samples a learner told that the stamps are
    #   the sample instants (``stamped``) integrates over (a 20-Hz vehicle with jitter); longer: a new window
    min_windows: int = 200  # windows before the first iteration (20 s: the slowest exploration tone)
    rows_per_tick: int = 10  # solver updates per control tick
    max_iterations: int = 10
    tol: float = 2e-3  # convergence: relative weight step below this
    warm_start: bool = True
    max_residual: float = 0.05  # validation: relative Bellman residual
    min_excitation: float = 1e-7  # validation: σ_min/σ_max of the regression rows
    model_free: ModelFreeSettings = field(default_factory=ModelFreeSettings)

    def __post_init__(self) -> None:
        if self.v_estimate not in V_ESTIMATES:
            raise ValueError(f"v_estimate must be one of {', '.join(V_ESTIMATES)}, got {self.v_estimate!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "LearnerConfig":
        """From :func:`dataclasses.asdict` output (a log's ``learner_config``); older logs lack new keys."""
        d = dict(data)
        mf = d.pop("model_free", None)
        return cls(**d, **({"model_free": ModelFreeSettings(**mf)} if mf else {}))

    def make_solver(self) -> Solver:
        if self.solver == "r3f2":
            return R3F2(rho=self.rho, p0=self.p0)
        if self.solver == "gd":
            return make_solver("gd", alpha=self.gd_alpha)
        return make_solver(self.solver)


@dataclass
class Validation:
    """Outcome of the checks on a set of learned weights."""

    ok: bool
    reason: str
    residual: float
    excitation: float
    retry: bool = False  # more data may settle it: collect and iterate again (model-free learner)
    restart: bool = False  # and start that attempt from the behaviour gain, not from these weights' gains
    uncertainty: float = float("nan")  # data-based relative uncertainty of P (model-free learner)


def validate(game: Game, bases: Bases, it: Iteration, Xi: np.ndarray, C: np.ndarray, cfg: LearnerConfig) -> Validation:
    """Finite weights, critic P > 0, nominal closed loop F - G K stable, residual small, excitation sufficient."""
    w = np.concatenate([it.Wc, it.Wa.T.reshape(-1), it.Wd.T.reshape(-1)])
    if not np.all(np.isfinite(w)):
        return Validation(False, "weights not finite", float("nan"), float("nan"))
    exc = excitation(Xi)
    residual = relative_residual(Xi, C, w)
    P = critic_weights_to_P(bases.critic, it.Wc)
    if np.min(np.linalg.eigvalsh(P)) <= 0:
        return Validation(False, "critic not positive definite", residual, exc)
    poles = np.linalg.eigvals(game.F - game.G @ it.K)
    if np.max(poles.real) >= 0:
        return Validation(False, "closed loop of the nominal model unstable", residual, exc)
    if residual > cfg.max_residual:
        return Validation(False, f"Bellman residual {residual:.1%} above {cfg.max_residual:.1%}", residual, exc)
    if exc < cfg.min_excitation:
        return Validation(False, f"excitation {exc:.1e} below {cfg.min_excitation:.0e}", residual, exc)
    return Validation(True, "ok", residual, exc)


def excitation(Xi: np.ndarray, core: tuple[int, ...] | None = None) -> float:
    """σ_min/σ_max of the regression rows: 0 when some weight direction is not seen by the data.

    ``core``: the columns that must be pinned down; the others are nuisance unknowns (projected out
    first, so a nuisance column the data never excite, such as the coupling of a reference component
    that stays zero, costs nothing, while one that mimics a core column does).
    """
    if core is not None and len(core) < Xi.shape[1]:
        rest = np.setdiff1d(np.arange(Xi.shape[1]), core)
        Z = Xi[:, rest]
        U, sz, _ = np.linalg.svd(Z, full_matrices=False)
        U = U[:, sz > sz[0] * 1e-9] if len(sz) and sz[0] > 0 else U[:, :0]
        Xc = Xi[:, list(core)]
        Xi = Xc - U @ (U.T @ Xc)
    s = np.linalg.svd(Xi, compute_uv=False)
    return float(s[-1] / s[0]) if len(s) == Xi.shape[1] and s[0] > 0 else 0.0


class PolicyIterationLearner:
    """What every online learner shares: bounded slices of policy iteration over its windows, the
    convergence test, validation, and the status a user reads.

    A learner supplies ``windows`` (how many it holds), ``min_windows``, ``n_weights``, the rows of
    the regression for target gains (``_rows(K, L)``), the :class:`Iteration` a weight vector makes
    (``_iteration``) and ``_validate``; optionally ``core_weights`` and ``_column_scales``. ``gain``
    is the validated K (u = -K ξ) or None.
    """

    name: str
    costs: Costs
    cfg: LearnerConfig
    #: an attempt that does not settle in max_iterations counts as a retry (more data, from K₀ again)
    #: instead of ending the learning (the model-free learner: noisy data may need more of it)
    retry_unsettled: bool = False

    def _init_iteration(self, K0: np.ndarray) -> None:
        self.status = LearnerStatus.COLLECTING
        self.history: list[Iteration] = []
        self.validations: list[Validation] = []
        self.gain: np.ndarray | None = None
        self._K = np.asarray(K0, dtype=float).copy()  # target gains of the next iteration
        self._K_start = self._K.copy()  # the behaviour gain every attempt from scratch starts from
        self._L = np.zeros_like(self._K)
        self._w_prev = np.zeros(self.n_weights)
        self._solver: Solver | None = None
        self._rows_now: tuple[np.ndarray, np.ndarray] | None = None
        self._row_i = 0
        self._n_used = 0
        self._pending_rows: tuple[np.ndarray, np.ndarray] | None = None
        self.revert_reason = ""
        self.seconds = 0.0  # wall time spent in policy iteration
        self.excitation = float("nan")  # σ_min/σ_max of the rows when iteration was last considered
        self.waiting = ""  # why iteration has not started although there are enough windows
        self._next_try = 0
        self._attempt_iterations = 0  # iterations since the last (re)start on more data
        self.retries = 0
        self.max_retries = 0  # how often "collect more and iterate again" is allowed

    # ------------------------------------------------------------------ to be supplied
    @property
    def windows(self) -> int:
        raise NotImplementedError

    @property
    def min_windows(self) -> int:
        return self.cfg.min_windows

    @property
    def n_weights(self) -> int:
        raise NotImplementedError

    @property
    def core_weights(self) -> tuple[int, ...] | None:
        """Indices of the weights the data must pin down (None: all); the rest are nuisance unknowns."""
        return None

    def _rows(self, K: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _iteration(self, j: int, w: np.ndarray, step: float, residual: float, windows: int) -> Iteration:
        raise NotImplementedError

    def _validate(self, it: Iteration, Xi: np.ndarray, C: np.ndarray) -> Validation:
        raise NotImplementedError

    # ------------------------------------------------------------------ iterations
    @property
    def done(self) -> bool:
        return self.status in (LearnerStatus.LEARNED, LearnerStatus.NOT_CONVERGED, LearnerStatus.REJECTED,
                               LearnerStatus.DISABLED, LearnerStatus.REVERTED)

    def revert(self, reason: str) -> None:
        """The learned gain misbehaved on the plant: give it up for good (the caller restores K₀)."""
        self.gain = None
        self.status = LearnerStatus.REVERTED
        self.revert_reason = reason

    def work(self) -> Iteration | None:
        """Advance policy iteration by at most ``rows_per_tick`` rows; returns a finished iteration."""
        if self.done:
            return None
        t0 = time.perf_counter()
        try:
            return self._work()
        finally:
            self.seconds += time.perf_counter() - t0

    def _work(self) -> Iteration | None:
        if self._solver is None:
            if self.windows < max(self.min_windows, self._next_try):
                return None
            if self._attempt_iterations == 0 and not self.history:  # the data must pin every weight down first
                Xi, C = self._rows(self._K, self._L)
                self._pending_rows = (Xi, C)
                self.excitation = excitation(Xi, self.core_weights)
                if self.excitation < self.cfg.min_excitation:
                    self.waiting = f"excitation {self.excitation:.1e} below {self.cfg.min_excitation:.0e}"
                    self._next_try = self.windows + self.min_windows // 4
                    return None
                self.waiting = ""
            self._start_iteration()
            self.status = LearnerStatus.ITERATING
        assert self._solver is not None and self._rows_now is not None
        Xi, C = self._rows_now
        end = min(self._row_i + self.cfg.rows_per_tick, len(C))
        for i in range(self._row_i, end):
            self._solver.update(Xi[i], float(C[i]))
        self._row_i = end
        if end < len(C):
            return None
        return self._finish_iteration()

    def run_to_completion(self) -> None:
        """Finish all iterations now (offline use; the flight uses :meth:`work`)."""
        while not self.done:
            if self._solver is None and self.windows < self.min_windows:
                raise ValueError(f"only {self.windows} windows; the learner needs {self.min_windows}")
            self.work()

    def _start_iteration(self) -> None:
        self._n_used = self.windows
        if self._pending_rows is not None and len(self._pending_rows[1]) == self._n_used:
            Xi, C = self._pending_rows
        else:
            Xi, C = self._rows(self._K, self._L)
        self._pending_rows = None
        self.waiting = ""
        # one global scale so an average row has unit norm: the least-squares answer is unchanged,
        # and R3F2's prior P₀ = p0 I means the same whatever the size of the errors in this flight
        scale = 1.0 / max(float(np.sqrt(np.mean(np.sum(Xi * Xi, axis=1)))), 1e-300)
        self._cols = self._column_scales(Xi)
        self._rows_now = (Xi * scale / self._cols, C * scale)
        self._solver = self.cfg.make_solver()
        first = not self.history
        self._solver.reset(len(self._w_prev), None if (first or not self.cfg.warm_start) else self._w_prev * self._cols)
        self._row_i = 0

    def _column_scales(self, Xi: np.ndarray) -> np.ndarray:
        """Per-column scales the solver works in (weights w·s): ones, i.e. none, by default."""
        return np.ones(Xi.shape[1])

    def _finish_iteration(self) -> Iteration:
        assert self._solver is not None and self._rows_now is not None
        ws = self._solver.weights
        w = ws / self._cols
        step = float(np.linalg.norm(w - self._w_prev) / max(np.linalg.norm(w), 1e-300))
        Xi, C = self._rows_now
        it = self._iteration(len(self.history) + 1, w, step, relative_residual(Xi, C, ws), self._n_used)
        self.history.append(it)
        self._w_prev = w
        self._solver, self._rows_now = None, None
        if not np.all(np.isfinite(w)):
            self.validations.append(Validation(False, "weights not finite", float("nan"), float("nan")))
            self.status = LearnerStatus.REJECTED
            return it
        self._K, self._L = it.K, it.L
        self._attempt_iterations += 1
        if self._attempt_iterations > 1 and step <= self.cfg.tol:
            v = self._validate(it, Xi, C)
            self.validations.append(v)
            if v.ok:
                self.gain = it.K
                self.status = LearnerStatus.LEARNED
            elif v.retry and self.retries < self.max_retries:
                self._collect_more(v.reason)  # not determined yet: iterate on from here
                if v.restart:  # or, where the iteration ended on nonsense, from K₀ again
                    self._start_over()
            else:
                self.status = LearnerStatus.REJECTED
        elif self._attempt_iterations >= self.cfg.max_iterations:
            if self.retry_unsettled and self.retries < self.max_retries:
                # the data did not settle the iteration (too few for the noise they carry): start over from
                # the behaviour gain, not from where the steps wandered to
                self._collect_more(f"policy iteration did not settle in {self._attempt_iterations} iterations on "
                                   f"{self._n_used} windows")
                self._start_over()
            else:
                self.status = LearnerStatus.NOT_CONVERGED
        return it

    def _collect_more(self, why: str) -> None:
        """A retry: collect half as much data again before the next attempt (``why`` is shown meanwhile)."""
        self.retries += 1
        self._attempt_iterations = 0
        self._next_try = int(self.windows * 1.5)
        self.waiting = why
        self.status = LearnerStatus.COLLECTING

    def _start_over(self) -> None:
        """The next attempt starts from the behaviour gain, not from where this one's steps went."""
        self._K, self._L = self._K_start.copy(), np.zeros_like(self._K_start)
        self._w_prev = np.zeros(self.n_weights)

    def describe(self) -> str:
        """One line for logs and status: what it does and why."""
        if self.status is LearnerStatus.COLLECTING:
            why = f"; {self.waiting}" if self.waiting else ""
            return f"{self.name}: {self.status.value} ({self.windows}/{max(self.min_windows, self._next_try)} windows{why})"
        if self.status is LearnerStatus.REJECTED and self.validations:
            return f"{self.name}: {self.status.value} ({self.validations[-1].reason})"
        if self.status is LearnerStatus.REVERTED:
            return f"{self.name}: {self.status.value} ({self.revert_reason})"
        return f"{self.name}: {self.status.value} (iteration {len(self.history)})"


class OnlineLearner(PolicyIterationLearner):
    """Off-policy IRL for one game, fed one sample per control tick, with the lumped disturbance
    estimated through the nominal model (SPEC §6 as first written; ``v_estimate = "nominal"``).

    ``ingest_tick(...)``: the plant's y, ẏ measured at t and the input u applied from t on.
    ``work()``: a bounded slice of policy iteration. ``gain``: the validated K (u = -K ξ) or None.
    """

    def __init__(self, game: Game, bases: Bases, K0: np.ndarray, cfg: LearnerConfig | None = None) -> None:
        self.game = game
        self.bases = bases
        self.K0 = K0
        self.cfg = cfg or LearnerConfig()
        self.name = game.name
        self.costs = game.costs
        self._parts: list[WindowMoments] = []
        self._moments: WindowMoments | None = None
        self._n_stacked = 0
        self._acc: dict | None = None  # the window being accumulated by ingest_tick
        self._prev_tick: tuple | None = None
        self.dropped_windows = 0  # windows discarded (irregular sampling, angle error at ±π, bad samples)
        self.rejected_samples = 0  # ticks refused because an input was not finite
        # the samples' stamps are the instants they were taken (a real autopilot's estimator, on its own
        # clock): windows are built by time from irregular samples. False: samples come every dt and a
        # stamp's error is jitter (our SITL), an interval 25 % off the period drops the window
        self.stamped = False
        self._init_iteration(K0)

    @property
    def n_weights(self) -> int:
        return self.bases.n_weights(self.game.m)

    def _rows(self, K: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return bellman_rows(self.moments(), -K.T, L.T, self.game)

    def _iteration(self, j: int, w: np.ndarray, step: float, residual: float, windows: int) -> Iteration:
        Wc, Wa, Wd = unpack_weights(w, self.bases, self.game.m)
        return Iteration(j, Wc.copy(), Wa.copy(), Wd.copy(), step, residual, windows)

    def _validate(self, it: Iteration, Xi: np.ndarray, C: np.ndarray) -> Validation:
        return validate(self.game, self.bases, it, Xi, C, self.cfg)

    # ------------------------------------------------------------------ data
    @property
    def windows(self) -> int:
        return len(self._parts)

    def moments(self) -> WindowMoments:
        """All windows so far, stacked (cached)."""
        if self._moments is None or self._n_stacked != len(self._parts):
            self._moments = WindowMoments.concat(self._parts)
            self._n_stacked = len(self._parts)
        return self._moments

    def ingest_tick(
        self,
        t: float,
        y: np.ndarray,
        yd: np.ndarray,
        u: np.ndarray,
        ref: np.ndarray,
        ref_nodes: np.ndarray,
        wrap: tuple[int, ...] = (),
    ) -> None:
        """One tick in the controller's own coordinates, for integrals taken inside the ticks.

        y, yd: the plant's measured y, ẏ (ξ = [y - y_r; ẏ - ẏ_r]); u: input held from t on;
        ref (2, d): y_r, ẏ_r at t; ref_nodes (G, 3, d): y_r, ẏ_r, ÿ_r at t + h·GAUSS_NODES.
        Each interval is integrated when its end sample arrives (compiled, a few µs), so a window
        costs the same on every tick.
        """
        y = np.asarray(y, dtype=float)
        yd = np.asarray(yd, dtype=float)
        ref = np.asarray(ref, dtype=float)
        if not all_finite(t, y, yd, u, ref, ref_nodes):
            # a sample that is not finite would poison every moment after it: refuse it, drop the
            # window it falls in, and start a new one at the next good sample
            self.rejected_samples += 1
            if self._acc is not None and self._acc["k"] > 0:
                self.dropped_windows += 1
            self._acc = self._prev_tick = None
            return
        d = len(y)
        xi = np.concatenate([y - ref[0], yd - ref[1]])
        for i in wrap:
            xi[i] = wrap_pi(xi[i])
        acc = self._acc
        if acc is None:
            rows = np.flatnonzero(np.any(self.game.G != 0, axis=1))
            wmask = np.zeros(d, dtype=np.int64)
            wmask[list(wrap)] = 1
            self._acc_static = (self.game.F[rows].copy(), np.linalg.inv(self.game.G[rows]), self.game.costs.Q.copy(), wmask)
            acc = self._acc = self._new_window(t, xi)
        else:
            prev = self._prev_tick
            h = t - prev[0]
            ok = 0.0 < h <= self.cfg.max_interval if self.stamped else abs(h - self.cfg.dt) <= 0.25 * self.cfg.dt
            if not ok:
                # a lost, repeated or late sample: the reference nodes assume the nominal period, so
                # this window is dropped and a new one starts here (counted)
                self.dropped_windows += 1
                acc = self._acc = self._new_window(t, xi)
                self._prev_tick = (float(t), y.copy(), yd.copy(), np.array(u, dtype=float),
                                   np.array(ref_nodes, dtype=float), ref)
                return
            Fl, Gli, Q, wmask = self._acc_static
            nodes = prev[4]
            if self.stamped and abs(h - self.cfg.dt) > REGULAR:  # the nodes were computed for the nominal period
                nodes = retime_nodes(prev[5], nodes, self.cfg.dt, h)
            accumulate_interval(t - prev[0], prev[1], prev[2], y, yd, prev[3], nodes, Fl, Gli, Q, wmask,
                                GAUSS_NODES, GAUSS_WEIGHTS, acc["Maa"], acc["Mua"], acc["Mvd"], acc["q"])
            acc["k"] += 1
            if wrap and any(abs(xi[i]) > 3.0 for i in wrap):
                acc["wrapped"] = True  # the angle error is near ±π: V is not periodic, drop the window
            full = acc["k"] == self.cfg.window_ticks
            if self.stamped:  # by time: the window spans at least T (the same ticks when they are regular)
                full = t - acc["t0"] >= self.cfg.window_ticks * self.cfg.dt - 0.5 * self.cfg.dt
            if full:
                c = self.bases.critic
                if acc.get("wrapped"):
                    self.dropped_windows += 1
                    acc = self._acc = self._new_window(t, xi)
                    self._prev_tick = (float(t), y.copy(), yd.copy(), np.array(u, dtype=float),
                                       np.array(ref_nodes, dtype=float), ref)
                    return
                self._parts.append(WindowMoments(
                    dphi_c=(c(xi) - c(acc["xi0"]))[None], q_int=acc["q"].copy(), Maa=acc["Maa"][None].copy(),
                    Mua=acc["Mua"][None].copy(), Mdd=acc["Maa"][None].copy(), Mvd=acc["Mvd"][None].copy(),
                    t0=np.array([acc["t0"]]), t1=np.array([t])))
                acc = self._acc = self._new_window(t, xi)
        self._prev_tick = (float(t), y.copy(), yd.copy(), np.array(u, dtype=float), np.array(ref_nodes, dtype=float),
                           ref)

    def _new_window(self, t: float, xi: np.ndarray) -> dict:
        if self.bases.actor.degrees != (1,) or self.bases.disturbance.degrees != (1,):
            raise ValueError("ingest_tick accumulates linear actor/disturbance bases; use subtick_moments otherwise")
        n, m = self.game.n, self.game.m
        return {"t0": float(t), "xi0": xi.copy(), "k": 0, "Maa": np.zeros((n, n)), "Mua": np.zeros((m, n)),
                "Mvd": np.zeros((m, n)), "q": np.zeros(1)}

    def residual_at(self, Wc: np.ndarray, Wa: np.ndarray, Wd: np.ndarray) -> float:
        """Relative Bellman residual of given weights on all windows so far (e.g. the exact solution)."""
        from controller.learning.irl import pack_weights

        Xi, C = bellman_rows(self.moments(), Wa, Wd, self.game)
        return relative_residual(Xi, C, pack_weights(Wc, Wa, Wd))

