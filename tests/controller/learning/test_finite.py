"""The learners' finiteness check against numpy's, element by element: any NaN or ±inf anywhere is found,
and huge finite values are finite."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.learning.finite import all_finite

_VALUE = st.one_of(st.floats(width=64), st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308]))


@settings(max_examples=400, deadline=None)
@given(t=_VALUE, a=st.lists(_VALUE, min_size=0, max_size=6), b=st.lists(_VALUE, min_size=1, max_size=9),
       as_list=st.booleans())
def test_it_is_numpys_isfinite_of_everything(t, a, b, as_list):  # noqa: ANN001
    arrays = (np.array(a, dtype=float), a if as_list else np.array(a, dtype=float), np.array(b).reshape(-1, 1))
    want = bool(np.isfinite(t)) and all(bool(np.all(np.isfinite(x))) for x in arrays)
    assert all_finite(t, *arrays) is want


def test_huge_values_are_finite_and_nothing_is_left_out():
    big = np.full(4, 1e308)  # (their sum would overflow: the check must not add them up)
    assert all_finite(0.0, big, [1e308], np.zeros((2, 3, 3)))
    assert not all_finite(0.0, big, [math.nan]) and not all_finite(math.inf, np.zeros(3))
    assert not all_finite(0.0, np.zeros(3), np.zeros(3), [[0.0, -math.inf]]) and all_finite(1.0)
