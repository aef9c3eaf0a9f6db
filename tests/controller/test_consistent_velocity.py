"""The consistent-velocity filter: the estimator's slow velocity error is replaced by the position's
rate of change, its fast content passes, and consistent data are left alone. The oracle is the
analytic motion the samples were made from."""

from __future__ import annotations

import numpy as np
import pytest

from controller.consistent_velocity import ConsistentVelocity

DT = 0.01  # [s]


def _motion(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A figure-eight-like path [m] and its exact velocity [m/s]."""
    p = np.stack([np.sin(0.5 * t), 0.5 * np.sin(t), 0.2 * np.cos(0.3 * t)], axis=1)
    v = np.stack([0.5 * np.cos(0.5 * t), 0.5 * np.cos(t), -0.06 * np.sin(0.3 * t)], axis=1)
    return p, v


def _run(f: ConsistentVelocity, t, p, v) -> np.ndarray:
    return np.array([f.update(tk, pk, vk) for tk, pk, vk in zip(t, p, v)])


def test_a_slow_velocity_error_is_removed():
    t = np.arange(0, 20, DT)
    p, v = _motion(t)
    err = np.stack([0.4 * np.ones_like(t), 0.3 * np.sin(0.2 * t), -0.2 * np.ones_like(t)], axis=1)  # slow, large
    out = _run(ConsistentVelocity(omega=20.0), t, p, v + err)
    late = t > 2.0
    assert np.abs(out[late] - v[late]).max() < 0.01  # was 0.4 m/s; measured 0.006 (the sine error is followed with the filter's lag)
    assert np.abs(err[late]).max() > 0.39


def test_fast_velocity_content_passes_without_lag():
    # the estimator's velocity is right and carries a fast component the position barely shows: it is kept
    t = np.arange(0, 10, DT)
    p, v = _motion(t)
    fast = np.stack([0.05 * np.sin(2 * np.pi * 20 * t)] * 3, axis=1)  # 20 Hz, well above 20 rad/s
    p_fast = p + np.stack([-0.05 / (2 * np.pi * 20) * np.cos(2 * np.pi * 20 * t)] * 3, axis=1)
    out = _run(ConsistentVelocity(omega=20.0), t, p_fast, v + fast)
    late = t > 2.0
    assert np.sqrt(((out - v - fast)[late] ** 2).mean()) < 0.2 * np.sqrt((fast[late] ** 2).mean())


def test_consistent_data_are_left_alone():
    t = np.arange(0, 20, DT)
    p, v = _motion(t)
    f = ConsistentVelocity(omega=20.0)
    out = _run(f, t, p, v)
    assert np.abs(out - v).max() < 2e-5  # the trapezoid prediction's own error on this path (measured 4e-6)


def test_irregular_samples_and_bad_input():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.004, 0.03, 2000))  # 33-250 Hz, jittered
    p, v = _motion(t)
    out = _run(ConsistentVelocity(omega=20.0), t, p, v + 0.3)
    assert np.abs(out[t > 3] - v[t > 3]).max() < 0.02
    f = ConsistentVelocity()
    f.update(1.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="forward in time"):
        f.update(1.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="omega > 0"):
        ConsistentVelocity(omega=0.0)
