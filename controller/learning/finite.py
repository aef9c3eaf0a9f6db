"""Whether every number of a tick's inputs is finite, in one numpy call (a learner's per-tick check)."""

from __future__ import annotations

import math

import numpy as np


def all_finite(t: float, *arrays) -> bool:  # noqa: ANN002 - arrays or sequences of numbers
    """``np.isfinite`` of ``t`` and of every element of ``arrays``, all true (the arrays flattened into one,
    checked at once)."""
    if not math.isfinite(t):
        return False
    return not arrays or bool(np.isfinite(np.concatenate([np.ravel(a) for a in arrays])).all())
