"""The sampling clock behind jittered stamps (controller/learning/sample_clock.py): its oracle is the tick
index the test itself stamped each sample with."""

from __future__ import annotations

import numpy as np
import pytest

from controller.learning.sample_clock import SampleClock


def _stamps(n: int, jitter_ms: float, seed: int, lost: float = 0.0):
    """Samples every 10 ms (some never sent), stamped in whole ms with jitter clipped to ±4 ms (our SITL)."""
    rng = np.random.default_rng(seed)
    k = np.flatnonzero(rng.random(n) >= lost)
    j = np.clip(np.round(rng.normal(0.0, jitter_ms, len(k))), -4, 4)
    return k, (10 * k + 1000 + j) / 1000.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_sample_is_given_its_own_tick_whatever_the_jitter_of_its_stamp(seed):
    # ekf-poor's 3 ms: two stamps 8 ms off each other are common, and judged by the interval from the
    # previous stamp more than 10 % of the samples would look lost or repeated (4.5-ms tolerance)
    k, t = _stamps(20000, 3.0, seed=seed, lost=0.05)
    clock = SampleClock(0.01)
    got = [clock.tick(x) for x in t]
    first = clock.acquire - 1  # the stamp that locks the clock is its tick 0
    assert all(g is None for g in got[:first]) and got[first] == 0
    want = k - k[first]
    wrong = [i for i in range(first, len(t)) if got[i] is not None and got[i] != want[i]]
    refused = [i for i in range(first, len(t)) if got[i] is None]
    assert not wrong and len(refused) < 0.002 * len(t)  # measured: 4, 5 and 8 of 20000 refused, none wrong
    by_interval = np.abs(np.diff(t) - 0.01 * np.diff(k)) > 0.0045  # the rule the clock replaced
    assert by_interval.mean() > 0.1


def test_a_stamp_off_the_clock_is_refused_and_a_shifted_clock_is_locked_to_again():
    clock = SampleClock(0.01, acquire=1)  # locked by its first stamp
    assert [clock.tick(t) for t in (1.000, 1.010, 1.020)] == [0, 1, 2]
    assert clock.tick(1.025) is None  # half a period off: no tick
    assert clock.tick(1.030) == 3  # the clock itself is unchanged
    # the stamps move to another phase for good (an estimator restarted): refused `relock` times, then
    # the clock starts anew from them
    shifted = [1.045, 1.055, 1.065, 1.075, 1.085]
    assert [clock.tick(t) for t in shifted] == [None, None, None, 0, 1]
    with pytest.raises(ValueError, match="tolerance"):
        SampleClock(0.01, tolerance=0.5)


def test_periods_between_stamps_by_the_interval_until_locked_then_by_the_clock():
    clock = SampleClock(0.01, acquire=3)
    # not locked: the interval decides (a whole number of periods within 0.45 dt, else None)
    assert [clock.periods(t) for t in (1.000, 1.010, 1.030)] == [None, 1, 2]  # the third stamp locks it
    assert clock.locked
    assert clock.periods(1.044) == 1  # 14 ms after the previous stamp, but the clock's next tick (which moves
    #                                   its phase by a quarter of that 4-ms offset, to 1.031 s)
    assert clock.periods(1.056) is None  # half a period off the clock
