"""Data from the linear error system ξ̇ = Fξ + G(u + v) of a game, for learner tests.

``simulate``: RK4 at 1 kHz with continuous signals; samples at 100 Hz as telemetry gives them. The behaviour
policy is u = -K_b ξ + e(t) (e: a sum of sinusoids, the exploration), v a sum of sinusoids.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def simulate(game, Kb, T=60.0, h=1e-3, every=10, seed=0, explore=1.0, v_amp=0.3):
    rng = np.random.default_rng(seed)
    n, m = game.n, game.m
    fe, pe = rng.uniform(0.3, 8.0, (m, 6)), rng.uniform(0, 2 * np.pi, (m, 6))
    fv, pv = rng.uniform(0.1, 3.0, (m, 3)), rng.uniform(0, 2 * np.pi, (m, 3))

    def e(t):
        return explore * np.sin(fe * t + pe).sum(1)

    def vsig(t):
        return v_amp * np.sin(fv * t + pv).sum(1)

    def f(t, x):
        return game.F @ x + game.G @ (-Kb @ x + e(t) + vsig(t))

    x = rng.normal(size=n)
    ts, xs, us, vs = [], [], [], []
    for k in range(int(round(T / h)) + 1):
        t = k * h
        if k % every == 0:
            ts.append(t)
            xs.append(x.copy())
            us.append(-Kb @ x + e(t))
            vs.append(vsig(t))
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(ts), np.array(xs), np.array(us), np.array(vs)



def simulate_tracking(A22, B, Kb, T=120.0, h=1e-3, every=10, seed=0, explore=(0.4, 0.2, 2.0), noise=(0.0, 0.0),
                      d=None, pattern=None, slow=None, lost=0.0):
    """Per-axis double integrators ÿ = A22 ẏ + B (u + d), tracking y_r(t) = sin(0.3 t + i) (known to the
    learner, as the controller's own reference), u = -K_b ξ_m + e(t), ξ_m = [y - y_r; ẏ - ẏ_r] + noise.

    Exact steps of 1 ms (the plant is linear, u held over each 10-ms tick, ``d`` over each step);
    samples every ``every`` steps. Returns per tick: t, the
    measured y, ẏ, the input held over the tick, the reference (y_r, ẏ_r) at the tick and (y_r, ẏ_r, ÿ_r)
    at the tick's Gauss nodes. ``explore``: amplitude and band [rad/s] of six sinusoids per axis;
    ``noise``: white σ of the measured y and ẏ; ``d(t)``: an external input (3,). ``pattern``: steps
    between samples, cycled (e.g. (8, 12): PX4's stamps 8 and 12 ms apart), instead of ``every``; the
    reference nodes are still those of the nominal period every·h, as the controller computes them.
    ``slow`` = (σ [m/s], τ [s], τ_p [s]): an estimator's slow error as well: a Gauss-Markov error of ẏ
    and, on y, its integral pulled back with time constant τ_p (the error of position aided by GNSS).
    The exploration's frequencies (3, 6) [rad/s] are returned as ``probe_freqs``. ``lost``: the
    probability that a sample never reaches the controller (never two in a row): it is not returned,
    and the input stays as it was over that tick, as a companion holds its last command.
    """
    from controller.learning.irl import GAUSS_NODES

    rng = np.random.default_rng(seed)
    amp, lo, hi = explore
    w = np.exp(rng.uniform(np.log(lo), np.log(hi), (3, 6)))
    ph = rng.uniform(0, 2 * np.pi, (3, 6))
    phase = np.arange(3.0)

    def ref(t):
        a = 0.3 * t + phase
        return np.stack([np.sin(a), 0.3 * np.cos(a), -0.09 * np.sin(a)])

    def e(t):
        return amp / np.sqrt(6) * np.sin(w * t + ph).sum(1)

    # the plant is linear and its input is held over each step: the exact discretisation, not RK4
    Z3 = np.zeros((3, 3))
    aug = np.zeros((9, 9))
    aug[:6, :6] = h * np.block([[Z3, np.eye(3)], [Z3, A22]])
    aug[:6, 6:] = h * np.vstack([Z3, B])
    E = expm(aug)
    Phi, Gam = E[:6, :6], E[:6, 6:]

    x = np.zeros(6)
    nv, npos = np.zeros(3), np.zeros(3)  # the slow error of ẏ and of y
    loss = np.random.default_rng(seed + 1000)  # its own stream: the other signals are the same with or without
    was_lost = True  # the first sample is never lost
    out = {k: [] for k in ("t", "y", "yd", "u", "ref", "ref_nodes")}
    dt = h * every
    steps = int(round(T / h))
    u = np.zeros(3)
    sample_at = None
    if pattern is not None:
        sample_at = set(np.cumsum([0] + [pattern[i % len(pattern)] for i in range(steps)]).tolist())
    for k in range(steps + 1):
        t = k * h
        if (k % every == 0) if sample_at is None else (k in sample_at):
            y_m = x[:3] + noise[0] * rng.normal(size=3) + npos
            yd_m = x[3:] + noise[1] * rng.normal(size=3) + nv
            was_lost = lost > 0 and not was_lost and loss.random() < lost
            if not was_lost:
                r = ref(t)
                xi = np.concatenate([y_m - r[0], yd_m - r[1]])
                u = -Kb @ xi + e(t)
                out["t"].append(t)
                out["y"].append(y_m)
                out["yd"].append(yd_m)
                out["u"].append(u.copy())
                out["ref"].append(r[:2])
                out["ref_nodes"].append(np.array([ref(t + dt * s) for s in GAUSS_NODES]))
        x = Phi @ x + Gam @ (u if d is None else u + d(t))
        if slow is not None:
            sv, tau, taup = slow
            nv = nv * np.exp(-h / tau) + sv * np.sqrt(1 - np.exp(-2 * h / tau)) * rng.normal(size=3)
            npos = npos + h * (nv - npos / taup)
    res = {k: np.array(v) for k, v in out.items()}
    res["probe_freqs"] = w
    return res


def feed_model_free(learner, data, work=True):
    """Feed per-tick data of :func:`simulate_tracking` to a ModelFreeLearner as the controller does."""
    from controller.learning.irl import GAUSS_NODES

    G = len(GAUSS_NODES)
    for k in range(len(data["t"])):
        u_nodes = None if k == 0 else np.repeat(data["u"][k - 1][None], G, axis=0)
        learner.ingest(data["t"][k], data["y"][k], data["yd"][k], u_nodes, data["ref"][k], data["ref_nodes"][k])
        if work and k % 2 == 0:
            learner.work()
