"""The paper's robust tracking controller: two zero-sum games, learned online (SPEC §4-6).

Each tick (telemetry in ENU/FLU -> commands):

1. reference ζ_r, ψ_r -> ξ₁ = [ζ - ζ_r; ζ̇ - ζ̇_r]
2. position game: u₁ = -K₁ ξ₁ (+ exploration while learning) -> (F, ϕ_r, θ_r) by the virtual control
3. attitude reference: (ϕ_r, θ_r) through the command filter, ψ_r from the trajectory ->
   ξ₂ = [ϑ - ϑ_r; ϑ̇ - ϑ̇_r] (yaw error wrapped)
4. attitude game: u₂ = -K₂ ξ₂ (+ exploration) = the Euler-coordinate torque of SPEC eq. (1)
5. both learners ingest (ξ, applied u) and do a bounded slice of policy iteration.

The learner is the paper's with the lumped disturbance estimated through the nominal model
(``v_estimate = "nominal"``, :class:`controller.learning.learner.OnlineLearner`), or the model-free one
(:class:`controller.learning.model_free_learner.ModelFreeLearner`), which sees only the measured signals,
the controller's own reference and the input it applied, and learns the game of the plant flown.

K starts as the behaviour gain (an LQR design on the nominal model with unit weights: stabilising,
deliberately not the game's answer) and becomes the learned gain once a learner validates it.
Pure computation: no sockets, no pymavlink, no simulator truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import scipy.linalg as sla

from controller import frames, reference
from controller.attitude_filter import CommandFilter
from controller.disturbance_estimate import DisturbanceObserver, coupling_term
from controller.gain_monitor import GainMonitor, MonitorConfig, stage_cost
from controller.games import Game, NominalModel, attitude_game, position_game
from controller.learning import known_terms
from controller.learning.bases import linear_basis, quadratic_basis
from controller.learning.exploration import Exploration
from controller.learning.input_lag import InputLag, interval_integral
from controller.learning.irl import GAUSS_NODES, Bases
from controller.learning.learner import LearnerConfig, LearnerStatus, OnlineLearner
from controller.learning.model_free_learner import ModelFreeLearner, calm_gate
from controller.reference import ReferenceSample, Trajectory
from controller.virtual_control import solve_virtual_control


@dataclass(frozen=True)
class Telemetry:
    """What the controller measures, converted at the MAVLink boundary to ENU world / FLU body.

    t: scenario time [s]; position [m]; velocity [m/s]; euler ZYX [rad]; body_rates FLU [rad/s].
    """

    t: float
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    body_rates: np.ndarray

    @property
    def euler_rates(self) -> np.ndarray:
        return frames.euler_rates_from_body_rates(self.euler, self.body_rates)


@dataclass(frozen=True)
class ControlOutput:
    """Commands and internals of one tick (ENU/FLU, SI).

    thrust [N]; attitude_ref: ZYX Euler [rad] the position game asks for (unfiltered roll/pitch
    command and ψ_r; what an attitude-only autopilot is sent);
    torque: u₂ [N m] in the paper's Euler coordinates; xi1, xi2 (6,); u1 [m/s²], u2 [N m] as applied.
    """

    t: float
    thrust: float
    attitude_ref: np.ndarray
    torque: np.ndarray
    xi1: np.ndarray
    xi2: np.ndarray
    u1: np.ndarray
    u2: np.ndarray
    reference: ReferenceSample
    learned: tuple[bool, bool]


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of the game-theoretic controller (defaults: the paper scenario)."""

    dt: float = 0.01  # control period [s]
    filter_omega: float = 20.0  # attitude-reference filter bandwidth [rad/s]
    learn: bool = True
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    # exploration while learning, per axis (None: the default of the learner in use, EXPLORATION)
    explore_position: float | None = None  # [m/s²]
    explore_attitude: float | None = None  # [N m]
    explore_band_position: tuple[float, float] | None = None  # [rad/s]
    explore_band_attitude: tuple[float, float] | None = None  # [rad/s]
    seed: int = 0
    tilt_max: float = 1.2  # [rad]
    thrust_max: float = math.inf  # [N]
    torque_max: tuple[float, float, float] = (math.inf, math.inf, math.inf)  # [N m]
    work_every: int = 1  # each learner works every 2·n ticks (the two games take turns)
    feedforward: bool = False  # add the reference terms of v (ζ̈_r, ζ̇_r, ϑ̇_r, ϑ̈_r)
    compensate: bool = False  # subtract the external disturbance estimated from telemetry
    compensation_tau: float = 0.1  # [s] low-pass of the disturbance estimate
    monitor: MonitorConfig = field(default_factory=MonitorConfig)  # when a learned gain is given up in flight


#: [m] the model-free learners take data once the vehicle is this far from where the flight began: on the
#: ground (and in its ground effect, within a rotor span or so) thrust does not move it as the game says.
#: Real ArduCopter sits 2.8 s on the ground after arming; those seconds in its data left the learner
#: undecided at 150 s (the halves 9.5 % apart); without them it validated, 1.3 % from the identified model
LEFT_GROUND_M = 1.0

#: Exploration per learner: (position [m/s²], attitude [N m], position band, attitude band [rad/s]).
#: The nominal-model learner excites above the loops' bandwidth (little tracking error per unit of
#: excitation; its v estimate needs no more); the model-free one must see the loops' own dynamics,
#: so it excites around and below their bandwidth (about 1 rad/s position, 2-3 rad/s attitude), where
#: a given measurement noise matters least.
EXPLORATION = {
    "nominal": (0.5, 0.05, (2.0, 10.0), (2.0, 10.0)),
    "model-free": (0.5, 0.1, (0.2, 2.0), (0.3, 3.0)),
}


def game_learner_config(lc: LearnerConfig, game: str) -> LearnerConfig:
    """The learner settings of one game: ``estimator = "iv-position"`` is instrumental variables for
    the position game (whose least squares the estimator's slow velocity error biases) and least
    squares for the attitude game (where IV's larger variance costs more than that bias)."""
    mf = lc.model_free
    if mf.estimator != "iv-position":
        return lc
    return replace(lc, model_free=replace(mf, estimator="iv" if game == "position" else "ls"))


def exploration_settings(cfg: "ControllerConfig") -> tuple[float, float, tuple, tuple]:
    """The exploration a controller config flies: its own values, else its learner's defaults."""
    d = EXPLORATION[cfg.learner.v_estimate]
    given = (cfg.explore_position, cfg.explore_attitude, cfg.explore_band_position, cfg.explore_band_attitude)
    return tuple(g if g is not None else x for g, x in zip(given, d))  # type: ignore[return-value]


class _Pending(NamedTuple):
    """What :meth:`GameTheoreticController.command` computed that :meth:`~GameTheoreticController.learn`
    uses beside its output (ENU/FLU, SI; ξ, u₂ and the reference are the output's)."""

    tel: Telemetry
    vc: object  # controller.virtual_control's solution
    extra1: np.ndarray
    extra2: np.ndarray
    att_ref: np.ndarray
    att_rate_ref: np.ndarray
    euler_rates: np.ndarray
    out: ControlOutput


class _LastTick(NamedTuple):
    """What the model-free learners need of the last tick: its time [s], the specific thrust commanded
    ‖a‖ = F/m [m/s²], the Euler angles and rates measured [rad, rad/s], the torque u₂ commanded [N m] and
    the velocity measured [m/s, ENU]."""

    t: float
    accel: float
    euler: np.ndarray
    rates: np.ndarray
    torque: np.ndarray
    velocity: np.ndarray


def angles_between(e0: np.ndarray, r0: np.ndarray, r1: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Euler angles and rates (G, 3) [rad, rad/s] at the Gauss nodes of an interval of h [s] from the
    angles e0 at its start and the rates r0, r1 at its ends, as :func:`controller.learning.irl_kernels.interpolate`
    does: rates linear, angles their integral."""
    s = GAUSS_NODES[:, None]
    return (e0[None] + 0.5 * s * h * ((2.0 - s) * r0[None] + s * r1[None]), r0[None] + s * (r1 - r0)[None])


def behaviour_gain(game: Game) -> np.ndarray:
    """A stabilising LQR gain on the nominal model with Q = I, R = I (not the game's solution)."""
    P = sla.solve_continuous_are(game.F, game.G, np.eye(game.n), np.eye(game.m))
    return game.G.T @ P


class GameTheoreticController:
    """Both games with their online learners; ``tick(telemetry)`` once per control period."""

    def __init__(self, model: NominalModel, trajectory: Trajectory, cfg: ControllerConfig | None = None,
                 gains: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.model = model
        self.trajectory = trajectory
        self.cfg = cfg or ControllerConfig()
        self.games = (position_game(model), attitude_game(model))
        self.bases = Bases(quadratic_basis(6), linear_basis(6), linear_basis(6))
        self.K_behaviour = tuple(behaviour_gain(g) for g in self.games) if gains is None else gains
        self.K = [np.array(k, dtype=float) for k in self.K_behaviour]
        lc = self.cfg.learner
        self.model_free = lc.v_estimate == "model-free"
        c = self.cfg
        explore = c.learn
        ep, ea, bp, ba = exploration_settings(c)
        self.exploration = (
            Exploration(ep if explore else 0.0, band=bp, seed=c.seed),
            Exploration(ea if explore else 0.0, band=ba, seed=c.seed + 1),
        )
        if self.model_free:
            mf = lc.model_free
            self.gate = calm_gate(mf)
            # every tone the controller injects, both games': the attitude game's probe moves the position too
            probes = [e.frequencies.ravel() for e in self.exploration]
            self.learners = tuple(
                ModelFreeLearner(g.name, g.costs, k, game_learner_config(lc, g.name), self.cfg.dt, wrap, self.gate, i,
                                 probe_freqs=probes, terms=mf.attitude_terms if g.name == "attitude" else "none")
                for i, (g, k, wrap) in enumerate(zip(self.games, self.K_behaviour, ((), (2,)))))
        else:
            self.gate = None
            self.learners = tuple(OnlineLearner(g, self.bases, k, lc) for g, k in zip(self.games, self.K_behaviour))
        if self.cfg.learn:
            from controller.learning.irl_kernels import warm_up, warm_up_model_free

            warm_up_model_free() if self.model_free else warm_up()  # compile now, not at the first learning tick
        self.filter = CommandFilter(omega=c.filter_omega, dt=c.dt)
        self._started = False
        self._ticks = 0
        self._start_position: np.ndarray | None = None  # [m, ENU] where the flight began
        self.airborne_at: float | None = None  # [s] when the vehicle had left it by LEFT_GROUND_M (model-free)
        self._torque_max = np.array(c.torque_max, dtype=float)
        self._torque_min = -self._torque_max
        self.observers = tuple(DisturbanceObserver(g, c.compensation_tau) for g in self.games)
        self._prev: dict | None = None  # last tick's reference and commands (for the observers)
        self.learner_inputs: list = []
        self.monitors = tuple(GainMonitor(c.dt, c.monitor) for _ in self.games)
        self._boosts = [0, 0]  # retries of each game's learner already answered with more exploration
        self.events: list[str] = []  # what happened to the learners this tick (switches, reverts), for the caller
        self._Kz = np.array(model.drag_translational) / model.mass
        self._Kt = np.array(model.drag_rotational)
        self._J = np.array(model.inertia)
        self._last: _LastTick | None = None  # the model-free learners' view of the last tick
        #: the actuators' lag as the data show it (model-free): position's thrust magnitude, attitude's torque
        terms = lc.model_free.attitude_terms
        # "auto" where the attitude learner can carry known terms (one game per axis, least squares)
        auto = terms == known_terms.AUTO and lc.model_free.structure == "axes" \
            and game_learner_config(lc, "attitude").model_free.estimator == "ls"
        #: the known signals the attitude lag's fit carries: the learner's, or those it may take ("auto")
        self._lag_terms = known_terms.CANDIDATE if auto else "none" if terms == known_terms.AUTO else terms
        self.lags = (InputLag(1, 3), InputLag(3, 3, extra=known_terms.count(self._lag_terms), optional=auto,
                                                  cols=known_terms.columns(self._lag_terms))) \
            if self.model_free and lc.model_free.input_lag else None
        #: this tick's (game, why, known terms from now on or None) data restarts, for logs and replay
        self.learner_restarts: list[tuple[int, str, str | None]] = []
        self._pending: _Pending | None = None  # what command() computed, for learn()
        self._ahead: tuple | None = None  # (t, reference, its feedforward) from prepare(t), for command()

    def set_sample_times(self, stamped: bool) -> None:
        """Whether the telemetry's stamps are the instants the samples were taken (a real autopilot's
        estimator, on its own clock: the learners build their windows by time from irregular samples)
        or samples come every period and a stamp's error is jitter (our SITL)."""
        for lr in self.learners:
            lr.stamped = bool(stamped)

    @property
    def learned(self) -> tuple[bool, bool]:
        return tuple(lr.status is LearnerStatus.LEARNED for lr in self.learners)  # type: ignore[return-value]

    def tick(self, tel: Telemetry) -> ControlOutput:
        """One control period: :meth:`command`, then :meth:`learn`."""
        self.command(tel)
        return self.learn()

    def command(self, tel: Telemetry) -> ControlOutput:
        """This period's commands from the telemetry (its ``learned`` as before this period's learning).
        :meth:`learn` must follow before the next command: a companion sends the commands in between, so
        the learners' work is off the path from telemetry to setpoint (the same arithmetic in the same
        order as :meth:`tick`)."""
        if self._pending is not None:
            raise RuntimeError("command() twice without learn(): call learn() after each command()")
        c, m = self.cfg, self.model
        ahead, self._ahead = self._ahead, None
        # the reference and its feedforward: prepare(t)'s if it was for this period's t
        _, ref, ff1 = ahead if ahead is not None and ahead[0] == tel.t else self._reference_part(tel.t)
        # ---- position game
        xi1 = np.concatenate([tel.position - ref.pos, tel.velocity - ref.vel])
        u1_cmd = -self.K[0] @ xi1 + self.exploration[0](tel.t)
        # feedforward and compensation act against v: for learning they are booked on the v channel
        # (G(u + v) is all the plant sees), so the u channel keeps the behaviour policy's excitation
        extra1 = np.zeros(3)
        if c.feedforward:  # cancel the reference part of v₁ = -(K_ζ/m) ζ̇_r - ζ̈_r + d_ζ/m + f_ϑ
            extra1 += ff1
        if c.compensate:
            extra1 -= self.observers[0].estimate
        u1_cmd = u1_cmd + extra1
        vc = solve_virtual_control(u1_cmd, ref.yaw, m.mass, m.gravity, c.thrust_max, c.tilt_max)
        # ---- attitude reference (filtered roll/pitch, analytic heading)
        if not self._started:
            self.filter.reset(np.array([vc.roll, vc.pitch]))
            self._started = True
        else:
            self.filter.advance()
        (r0, r1), (rd0, rd1) = self.filter.x.tolist(), self.filter.xdot.tolist()
        att_ref = np.array([r0, r1, ref.yaw])
        att_rate_ref = np.array([rd0, rd1, ref.yaw_rate])
        self.filter.set(np.array([vc.roll, vc.pitch]))
        # ---- attitude game
        e_att = tel.euler - att_ref
        e_att[2] = frames.wrap_pi(e_att[2])
        euler_rates = tel.euler_rates
        xi2 = np.concatenate([e_att, euler_rates - att_rate_ref])
        u2 = -self.K[1] @ xi2 + self.exploration[1](tel.t)
        att_acc_ref = np.array([*self.filter.xddot.tolist(), ref.yaw_acc])
        extra2 = np.zeros(3)
        if c.feedforward:  # cancel the reference part of v₂ = -K_ϑ ϑ̇_r - J ϑ̈_r + d_ϑ
            extra2 += self._Kt * att_rate_ref + self._J * att_acc_ref
        if c.compensate:
            extra2 -= self.observers[1].estimate
        u2 = np.minimum(np.maximum(u2 + extra2, self._torque_min), self._torque_max)  # (np.clip's, cheaper)
        out = ControlOutput(tel.t, vc.thrust, np.array([vc.roll, vc.pitch, ref.yaw]), u2, xi1, xi2,
                            vc.u1_applied, u2, ref, self.learned)
        self._pending = _Pending(tel, vc, extra1, extra2, att_ref, att_rate_ref, euler_rates, out)
        return out

    def prepare(self, t: float) -> None:
        """What the command at scenario time t [s] needs and no telemetry decides, computed ahead: the
        reference there and its feedforward, the exploration's sinusoids, the command filter's step. A
        companion calls it after :meth:`learn`, while it waits for the vehicle; :meth:`command` takes it if
        its telemetry is at t and computes the same numbers itself otherwise (the trajectory is a function
        of t alone)."""
        self._ahead = self._reference_part(t)
        for e in self.exploration:
            e.prepare(t)
        if self._started:
            self.filter.prepare()

    def _reference_part(self, t: float) -> tuple:
        """(t, the reference at t [s], its feedforward on u₁ or None): the part of command that needs no telemetry."""
        ref = self.trajectory.sample(t)
        return t, ref, ref.acc + self._Kz * ref.vel if self.cfg.feedforward else None

    def learn(self) -> ControlOutput:
        """The rest of the period :meth:`command` began: the observers, the gain monitors and the
        learners' slice of work. Returns that period's output with ``learned`` as it is now."""
        p, self._pending = self._pending, None
        if p is None:
            raise RuntimeError("learn() without command(): call command(telemetry) first")
        c, m = self.cfg, self.model
        tel, vc, extra1, extra2, att_ref, att_rate_ref, euler_rates, out = p
        ref, xi1, xi2, u2 = out.reference, out.xi1, out.xi2, out.u2
        if c.compensate:
            self._observe(tel, ref, att_ref, att_rate_ref, xi1, xi2, vc, u2)
        # ---- the learned gains on the plant: back to the behaviour policy if one misbehaves
        self.events = []
        for i, (game, xi, u) in enumerate(zip(self.games, (xi1, xi2), (vc.u1_applied - extra1, u2 - extra2))):
            lr = self.learners[i]
            using = lr.status is LearnerStatus.LEARNED and lr.gain is not None and self.K[i] is lr.gain
            why = self.monitors[i].observe(stage_cost(xi, u, game.costs.Q, game.costs.R), using)
            if why is not None:
                lr.revert(why)
                self.K[i] = np.array(self.K_behaviour[i], dtype=float)
                self.events.append(lr.describe())
        # ---- learning (integrals inside each tick: the reference is ours and known exactly there)
        self.learner_inputs = []  # this tick's (game, ingest_tick arguments, worked): for logs and replay
        self.learner_restarts = []
        if c.learn and self.model_free and self.airborne_at is None:
            if self._start_position is None:
                self._start_position = np.array(tel.position, dtype=float)
            if np.linalg.norm(tel.position - self._start_position) > LEFT_GROUND_M:
                self.airborne_at = tel.t
                self.events.append(f"learners: the vehicle is {LEFT_GROUND_M:g} m from where it began: data from "
                                   f"t = {tel.t:.2f} s on")
        if c.learn and not all(lr.done for lr in self.learners) and (not self.model_free or self.airborne_at is not None):
            offsets = c.dt * GAUSS_NODES
            nodes = reference.at_nodes(self.trajectory, [tel.t + o for o in offsets.tolist()])
            for i, lr in enumerate(self.learners):
                if lr.done:
                    self.exploration[i].stop(tel.t)  # learned, or gave up: exploring further is only cost
                    if self.gate is not None:  # e.g. disabled from outside (the autopilot closes that loop):
                        self.gate.retire(i)  # the other game's windows must not wait for its blocks
                    continue
                if i == 0:
                    ref_t = np.array([ref.pos, ref.vel])
                    ref_n = nodes.translation
                    if self.model_free:  # the input the plant got over the last tick, everything included
                        args = (tel.t, tel.position, tel.velocity, self._realised_u1(tel, euler_rates, i), ref_t, ref_n, ())
                    else:  # feedforward and compensation are booked on v
                        args = (tel.t, tel.position, tel.velocity, vc.u1_applied - extra1, ref_t, ref_n, ())
                else:
                    inside = self.filter.inside(offsets)  # (G, 3, 2): roll/pitch, their rates and accelerations
                    ref_n = np.concatenate([inside, nodes.yaw[:, :, None]], axis=2)
                    ref_t = np.array([att_ref, att_rate_ref])
                    if self.model_free:
                        args = (tel.t, tel.euler, euler_rates, self._realised_u2(tel, euler_rates, i), ref_t, ref_n, (2,))
                    else:
                        args = (tel.t, tel.euler, euler_rates, u2 - extra2, ref_t, ref_n, (2,))
                if self.model_free:
                    # the calm gate judges the error per unit of exploration: a raised exploration is
                    # not a disturbance
                    lr.gate_scale = self.exploration[i].scale_at(tel.t)
                    if lr.iv:
                        lr.probe_scale = np.array([e.multiple(tel.t) for e in self.exploration])
                    lr.ingest(*args[:6])
                else:
                    lr.ingest_tick(*args)
                self.learner_inputs.append((i, args, (self._ticks + i) % (2 * c.work_every) == 0))
                if (self._ticks + i) % (2 * c.work_every) == 0:  # the two games take turns
                    lr.work()
                    if self.model_free and lr.retries > self._boosts[i]:
                        self._boost_exploration(i, lr, tel.t)
                    if lr.status is LearnerStatus.LEARNED and lr.gain is not None:
                        self.K[i] = lr.gain
                        self.exploration[i].stop(tel.t)
                    if lr.done:
                        self.events.append(lr.describe())
                        if self.gate is not None:
                            self.gate.retire(i)  # the other game's windows no longer wait for this one's blocks
        self._ticks += 1
        if self.model_free:
            a = vc.u1_applied + np.array([0.0, 0.0, m.gravity])
            self._last = _LastTick(tel.t, float(np.linalg.norm(a)), tel.euler.copy(), euler_rates.copy(),
                                   np.array(u2, dtype=float), np.array(tel.velocity, dtype=float))
        learned = self.learned
        return out if learned == out.learned else replace(out, learned=learned)

    def _boost_exploration(self, i: int, lr, t: float) -> None:  # noqa: ANN001
        """The halves of the data disagree: the learner collects more, and more excitation makes the
        new data count more (the spread scales as measurement noise over excitation). Not while another
        game flies its learned gain: the extra excitation would shake that game too, beyond what its
        in-flight watch measured the behaviour policy at."""
        self._boosts[i] = lr.retries
        if any(other.status is LearnerStatus.LEARNED for j, other in enumerate(self.learners) if j != i):
            return
        mf = self.cfg.learner.model_free
        before = self.exploration[i].scale
        after = self.exploration[i].boost(mf.explore_boost, t, mf.max_explore_scale)
        if after > before:
            self.events.append(f"{lr.name}: {lr.waiting}; exploration raised to x{after:g}")

    def _realised_u1(self, tel: Telemetry, euler_rates: np.ndarray, i: int) -> np.ndarray | None:
        """u₁ = ‖a‖ R(ϑ(τ)) b_z - g b_z at the Gauss nodes of the last tick [m/s², ENU]: the specific
        force the controller commanded (‖a‖ = F/m, held; seen through the thrust's lag where one was
        found) along the thrust axis the vehicle *measured* (ϑ between the two samples as
        :func:`controller.learning.irl_kernels.interpolate` does: rates linear, angles their trapezoid), so the
        attitude loop's lag is in the input, not in an unknown v."""
        last = self._last
        if last is None or not tel.t > last.t:
            return None
        h = tel.t - last.t
        eul, _ = angles_between(last.euler, last.rates, euler_rates, h)
        axis, g = frames.thrust_axis(eul), np.array([0.0, 0.0, self.model.gravity])
        if self.lags is None:
            return last.accel * axis - g
        cmd = np.array([last.accel])
        every = self.lags[i].nodes(h, cmd)[:, :, :1] * axis[None] - g  # (candidates, G, 3)
        return self._through_lag(i, h, last.velocity, tel.velocity, every, cmd)

    def _realised_u2(self, tel: Telemetry, euler_rates: np.ndarray, i: int) -> np.ndarray | None:
        """u₂ at the Gauss nodes of the last tick [N m]: the torque commanded (held), seen through the
        actuators' lag where one was found."""
        last = self._last
        if last is None or not tel.t > last.t:
            return None
        if self.lags is None:
            return np.repeat(last.torque[None], len(GAUSS_NODES), axis=0)
        h = tel.t - last.t
        every = self.lags[i].nodes(h, last.torque)  # (candidates, G, 3)
        extra = None
        if self.lags[i].extra and not self.lags[i].decided:  # the known signals in the lag's fit
            eul, rates = angles_between(last.euler, last.rates, euler_rates, h)
            extra = interval_integral(known_terms.signals(self._lag_terms, eul, rates, every), h)  # (c, q)
        return self._through_lag(i, h, last.rates, euler_rates, every, last.torque, extra)

    def _through_lag(self, i: int, h: float, yd0: np.ndarray, yd1: np.ndarray, every: np.ndarray,
                     cmd: np.ndarray, extra: np.ndarray | None = None) -> np.ndarray:
        """Game i's input over the last interval of h [s] as its learner sees it: ``every`` candidate
        lag's (c, G, m) fitted against the rates yd0 -> yd1; the command ``cmd`` held moves the filters
        on. When the choice falls on a lag > 0, the learner starts its data afresh."""
        lag = self.lags[i]
        if not lag.decided and lag.observe(self._last.t, h, yd0, yd1, interval_integral(every, h), extra):
            self.events.append(f"{self.learners[i].name}: {lag.reason}")
            terms = self._lag_terms if lag.optional and lag.terms else None
            if lag.tau > 0 or terms is not None:
                self.learners[i].discard_data(lag.reason, terms)
                self.learner_restarts.append((i, lag.reason, terms))
        lag.advance(h, cmd)
        return lag.chosen(every)

    def _observe(self, tel, ref, att_ref, att_rate_ref, xi1, xi2, vc, u2) -> None:  # noqa: ANN001
        """Feed the disturbance observers, removing what the controller knows over the last period."""
        known1 = known2 = None
        p = self._prev
        if p is not None:
            h = tel.t - p["t"]
            known1 = -self._Kz * (ref.pos - p["ref_pos"]) / h - (ref.vel - p["ref_vel"]) / h
            m = self.model.mass
            known1 = known1 + 0.5 * (
                coupling_term(p["F"], m, p["euler"], p["cmd_att"]) + coupling_term(p["F"], m, tel.euler, p["cmd_att"])
            )
            d_att = att_ref - p["att_ref"]
            d_att[2] = frames.wrap_pi(d_att[2])
            known2 = -self._Kt * d_att / h - self._J * (att_rate_ref - p["att_rate_ref"]) / h
        self.observers[0].update(tel.t, xi1, vc.u1_applied, known1)
        self.observers[1].update(tel.t, xi2, u2, known2)
        self._prev = {
            "t": tel.t, "ref_pos": ref.pos, "ref_vel": ref.vel, "F": vc.thrust, "euler": tel.euler,
            "cmd_att": np.array([vc.roll, vc.pitch, ref.yaw]), "att_ref": att_ref, "att_rate_ref": att_rate_ref,
        }
