"""R3F2's covariance update, compiled, against its numpy form to the bit: the same P and Ŵ after every row
(ρ = 1 and forgetting), so a flight's learned weights keep their digits."""

from __future__ import annotations

import numpy as np
import pytest

from controller.learning.solvers import R3F2


@pytest.mark.parametrize("rho", [1.0, 0.995, 0.9])
def test_the_update_is_numpys_to_the_bit(rho):  # noqa: ANN001
    rng = np.random.default_rng(17)
    n = 57  # the position game's weights (critic 21, actor 18, disturbance 18)
    s = R3F2(rho=rho, p0=1e4)
    s.reset(n)
    P, w = 1e4 * np.eye(n), np.zeros(n)
    for k in range(400):
        row, c = rng.normal(size=n) * rng.choice([1e-3, 1.0, 30.0]), float(rng.normal())
        s.update(row, c)
        Pr = P @ row  # the update as written with numpy
        sigma = rho + row @ Pr
        e = c - row @ w
        w = w + Pr * (e / sigma)
        P = (P - np.outer(Pr, Pr) / sigma) / rho
        assert np.array_equal(s.covariance, P) and np.array_equal(s.weights, w), k
