"""Data from the linear error system ξ̇ = Fξ + G(u + v) of a game, for learner tests.

RK4 at 1 kHz with continuous signals; samples at 100 Hz as telemetry gives them. The behaviour
policy is u = -K_b ξ + e(t) (e: a sum of sinusoids, the exploration), v a sum of sinusoids.
"""

from __future__ import annotations

import numpy as np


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

