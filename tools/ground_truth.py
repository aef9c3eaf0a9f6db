"""The game the companion actually plays on a plant: what every learner is checked against.

For evaluation only: it reads the plant's vehicle file (or the simulator's truth), which no
controller may see. Two ways, which agree where both apply:

- :func:`flown_games` *derives* it from the plant's and the companion's vehicle files and the
  companion's own virtual control. Position: the companion commands a specific force ‖a‖ = F/m_n
  along its thrust axis; the plant realises F·s_F/m_t (s_F: the plant's thrust per unit of the
  companion's normalised thrust), so u₁ enters as G₁ = [0; β I], β = s_F m_n / m_t, under drag
  -K_ζ/m_t. Attitude (paper model): J_t ϑ̈ = -K_ϑ,t ϑ̇ + s_τ u₂, so G₂ = [0; J_t⁻¹ s_τ]. Exact for
  the paper plant; for the rigid body (motor lag, body torques, gyroscopic terms) a first order.
- :func:`identify_games` *identifies* the linear error dynamics ÿ = A₂₂ẏ + B(u + d) + c from the
  simulator's noise-free truth (states, the commands applied, the disturbance it applied), by least
  squares on each tick's velocity increment: where the plant is not exactly linear, the linearisation
  the flight actually had.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller import frames
from controller.games import Costs, Game
from sitl_sim.vehicle import VehicleParams


def _game(name: str, A22: np.ndarray, B: np.ndarray, costs: Costs | None = None, A21: np.ndarray | None = None) -> Game:
    Z, I = np.zeros((3, 3)), np.eye(3)
    return Game(name, np.block([[Z, I], [Z if A21 is None else A21, A22]]), np.vstack([Z, B]), costs or Costs.paper())


def flown_games(plant: VehicleParams, nominal: VehicleParams, thrust_scale: float = 1.0,
                torque_scale: np.ndarray | float = 1.0, costs: tuple[Costs, Costs] | None = None) -> tuple[Game, Game]:
    """(position, attitude) games of ``plant`` flown by a companion that believes ``nominal``.

    thrust_scale: newtons the plant makes per newton the companion commands (1 in process; over
    MAVLink plant.thrust_max / nominal.thrust_max, the normalisation's two ends); torque_scale (3,)
    likewise for torque.
    """
    bp, bn = plant.body, nominal.body
    costs = costs or (Costs.paper(), Costs.paper())
    beta = thrust_scale * bn.mass / bp.mass
    pos = _game("position", -np.diag(bp.drag_translational) / bp.mass, beta * np.eye(3), costs[0])
    Jinv = np.diag(1.0 / np.asarray(bp.inertia, dtype=float))
    att = _game("attitude", -Jinv @ np.diag(bp.drag_rotational), Jinv @ np.diag(np.broadcast_to(torque_scale, 3)), costs[1])
    return pos, att


def mavlink_scales(plant: VehicleParams, nominal: VehicleParams) -> tuple[float, np.ndarray]:
    """Thrust and torque scales of a MAVLink flight: the companion normalises by its file, the SITL by its own."""
    return plant.thrust_max / nominal.thrust_max, plant.torque_max / nominal.torque_max


@dataclass(frozen=True)
class Identified:
    """An identified game and how well the linear model fits the truth (relative RMS of the fit)."""

    game: Game
    c: np.ndarray  # constant input [rad/s², m/s²]
    fit: float
    fits: np.ndarray | None = None  # each axis's relative RMS residual, where identified per axis


def _identify(name: str, h: np.ndarray, yd0: np.ndarray, yd1: np.ndarray, u_int: np.ndarray, costs: Costs,
              extra: np.ndarray | None = None) -> Identified:
    """ẏ₁ - ẏ₀ = A₂₂ ∫ẏ + B ∫u + c h (+ Γ ∫s) for each interval (∫ẏ by the trapezoid; u_int = ∫u; h (K, 1);
    ``extra`` (K, q): ∫ of known nonlinear signals, fitted and left out of the game)."""
    dyd = yd1 - yd0
    X = np.concatenate([0.5 * (yd0 + yd1) * h, u_int, h] + ([] if extra is None else [extra]), axis=1)
    th, *_ = np.linalg.lstsq(X, dyd, rcond=None)
    d = yd0.shape[1]
    A22, B, c = th[:d].T, th[d:2 * d].T, th[2 * d]
    r = dyd - X @ th
    return Identified(_game(name, A22, B, costs), c, float(np.sqrt(np.mean(r * r)) / np.sqrt(np.mean(dyd * dyd))))


def identify_games(t: np.ndarray, velocity: np.ndarray, euler: np.ndarray, euler_rates: np.ndarray,
                   thrust: np.ndarray, torque: np.ndarray, d_force: np.ndarray, d_torque: np.ndarray,
                   nominal_mass: float, gravity: float, thrust_scale: float = 1.0,
                   torque_scale: np.ndarray | float = 1.0, mask: np.ndarray | None = None,
                   costs: tuple[Costs, Costs] | None = None,
                   realised: tuple[np.ndarray, np.ndarray] | None = None,
                   attitude_terms: str = "none") -> tuple[Identified, Identified]:
    """Identify both games from per-tick truth (ENU/FLU, SI): t (N,); velocity, euler, euler_rates (N, 3);
    thrust [N] and torque (N, 3) [N m] *as the companion commanded them*, held from each tick; the
    disturbance force [N] and torque [N m] the simulator applied at each tick; ``mask`` (N-1,) picks
    the intervals to use (e.g. after the opening transient); intervals in which the disturbance steps
    are left out (their end samples do not say what acted inside).

    The position input is the companion's u₁ = (F/m_n) R(ϑ) b_z - g b_z along the *true* thrust axis
    (trapezoid over the tick) plus the external force in the same units (d/(m_n s_F), so that B
    multiplies both alike); the attitude input is u₂ + d_ϑ/s_τ.

    ``realised``: the thrust (N,) [N] and torque (N, 3) [N m] the actuators *made* at each tick (the rigid
    body's rotors lag their command), integrated by the trapezoid in place of the commands: the game of
    the body, without the actuators' lag (which a learner finds from the data; controller/learning/input_lag.py).
    ``attitude_terms``: known signals of the rigid body's Euler-angle nonlinearity (controller/learning/known_terms.py)
    fitted beside the attitude game and left out of it: its *linear part*, the linearisation at hover.
    """
    costs = costs or (Costs.paper(), Costs.paper())
    h = np.diff(t)[:, None]
    axis = frames.thrust_axis(euler)  # (N, 3)
    if realised is None:  # the commands, held over each tick
        u1 = (thrust[:-1, None] / nominal_mass) * 0.5 * (axis[:-1] + axis[1:]) - np.array([0.0, 0.0, gravity])
        tq = torque[:-1]
    else:
        f = np.asarray(realised[0], dtype=float)[:, None] * axis / (nominal_mass * thrust_scale)
        u1 = 0.5 * (f[:-1] + f[1:]) - np.array([0.0, 0.0, gravity])
        tau = np.asarray(realised[1], dtype=float) / np.broadcast_to(torque_scale, 3)
        tq = 0.5 * (tau[:-1] + tau[1:])
    u1 = (u1 + 0.5 * (d_force[:-1] + d_force[1:]) / (nominal_mass * thrust_scale)) * h
    u2 = (tq + 0.5 * (d_torque[:-1] + d_torque[1:]) / np.broadcast_to(torque_scale, 3)) * h
    k = np.ones(len(h), dtype=bool) if mask is None else np.asarray(mask, dtype=bool).copy()
    # an interval in which the disturbance switches on or off is not integrated by its two end samples
    d = np.hstack([d_force, d_torque])
    scale = max(float(np.max(np.abs(d))), 1e-300)
    k &= ~(np.max(np.abs(np.diff(d, axis=0)), axis=1) > 0.05 * scale)
    pos = _identify("position", h[k], velocity[:-1][k], velocity[1:][k], u1[k], costs[0])
    extra = None
    if attitude_terms != "none":
        from controller.learning.known_terms import signals

        mid = lambda x: 0.5 * (x[:-1] + x[1:])  # noqa: E731
        extra = signals(attitude_terms, mid(euler), mid(euler_rates), tq)[k] * h[k]
    att = _identify("attitude", h[k], euler_rates[:-1][k], euler_rates[1:][k], u2[k], costs[1], extra)
    return pos, att


def axis_errors(P: np.ndarray, ref: np.ndarray) -> list[float]:
    """The relative error of each axis's 2 x 2 block of a position game's P (y_i - y_ri, ẏ_i - ẏ_ri) against
    ``ref``'s: an axis a linear model does not fit says nothing of the others."""
    from controller.gare import relative_error

    return [relative_error(P[np.ix_(ix, ix)], ref[np.ix_(ix, ix)]) for ix in ([i, i + 3] for i in range(3))]


def identify_from_learner_inputs(t: np.ndarray, velocity: np.ndarray, u_nodes: np.ndarray, max_interval: float = 0.06,
                                 costs: Costs | None = None, name: str = "position", chunk: int = 10,
                                 after: float = 10.0, block: float | None = None) -> Identified:
    """Identify a game's linear error dynamics, per axis, ÿ_i = a_i ẏ_i + b_i u_i + c_i, from what its
    model-free learner ingested in a flight (a log's ``/learner/<game>/input``): t (N,) [s], the measured
    rates ẏ (N, d) and the input the plant got over the interval ending at each tick, at its Gauss nodes
    (N, G, d) (row 0 unused). For a real autopilot, whose truth nobody has: the linearisation the flight
    had, from the flight's own data (evaluation only; the learner never sees it).

    Runs of ``chunk`` consecutive good intervals are summed (0.1 s at 100 Hz), so that the velocity
    increments stand above the estimator's noise; an interval longer than ``max_interval`` [s] or not
    moving forward ends a run. Intervals before ``after`` [s] of scenario time are left out: a real
    vehicle starts on the ground, where thrust moves nothing (ArduCopter's vertical gain read 0.12
    with them, 1.05 without). ``fit``: the worst axis's relative RMS residual; ``fits``: each axis's.
    ``block`` [s]: c is not one constant but a constant and a trend of its own in each block of that length
    (an unknown input that varies slowly, as the learners take it: an estimator's tilt error on PX4 SIH);
    ``c`` is then the mean over the blocks.
    """
    from controller.learning.irl import GAUSS_WEIGHTS

    t = np.asarray(t, dtype=float)
    v = np.asarray(velocity, dtype=float)
    h = np.diff(t)
    ok = (h > 0) & (h <= max_interval) & (t[:-1] >= after)
    u_int = np.einsum("g,kgd->kd", GAUSS_WEIGHTS, np.asarray(u_nodes, dtype=float)[1:]) * h[:, None]
    v_int = 0.5 * (v[:-1] + v[1:]) * h[:, None]
    dv = np.diff(v, axis=0)
    chunks: list[np.ndarray] = []
    for run in np.split(np.arange(len(h)), np.flatnonzero(~ok)):
        run = run[ok[run]]
        chunks += [run[j:j + chunk] for j in range(0, len(run) - chunk + 1, chunk)]
    if len(chunks) < 10:
        raise ValueError(f"only {len(chunks)} runs of {chunk} good intervals to identify {name} from: fly longer")
    H, Vi, Ui, dV = (np.array([a[c].sum(axis=0) for c in chunks]) for a in (h, v_int, u_int, dv))
    if block is None:
        C = H[:, None]  # one constant unknown input
    else:
        tm = np.array([t[c[0]] + 0.5 * h[c].sum() for c in chunks])  # [s] each run's middle
        k = np.floor((tm - tm[0]) / block).astype(int)
        rel = tm - tm[0] - (k + 0.5) * block  # [s] from its block's middle
        C = np.zeros((len(H), 2 * (k.max() + 1)))
        C[np.arange(len(H)), 2 * k] = H
        C[np.arange(len(H)), 2 * k + 1] = H * rel
    d = v.shape[1]
    a, b, c, fits = np.zeros(d), np.zeros(d), np.zeros(d), np.zeros(d)
    for i in range(d):
        X = np.column_stack([Vi[:, i], Ui[:, i], C])
        theta, *_ = np.linalg.lstsq(X, dV[:, i], rcond=None)
        a[i], b[i], c[i] = theta[0], theta[1], float(np.mean(theta[2::2] if block is not None else theta[2:]))
        r = dV[:, i] - X @ theta
        fits[i] = float(np.sqrt(np.mean(r * r) / np.mean(dV[:, i] ** 2)))
    return Identified(_game(name, np.diag(a), np.diag(b), costs or Costs.paper()), c, float(fits.max()), fits)
