"""Performance indices of a flight (SPEC §7): J̄_i = (1/T) ∫ (ξ_iᵀQ̂ξ_i + u_iᵀR̂u_i) dt, tracking errors."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from controller.games import Costs


@dataclass(frozen=True)
class FlightMetrics:
    """J̄₁, J̄₂ (no -η²‖v‖² term, as Table 2), RMS/max position [m] and yaw [rad] errors."""

    J1: float
    J2: float
    rms_pos: float
    max_pos: float
    rms_pos_after_10s: float
    max_pos_after_10s: float
    rms_yaw: float
    max_yaw: float
    rms_yaw_after_10s: float
    duration: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def flight_metrics(t: np.ndarray, xi1: np.ndarray, u1: np.ndarray, xi2: np.ndarray, u2: np.ndarray,
                   yaw_err: np.ndarray, dt: float, costs: tuple[Costs, Costs] = (Costs.paper(), Costs.paper())) -> FlightMetrics:
    """From per-tick samples (each held over one period dt): rectangle rule, as the input is held."""
    T = len(t) * dt
    q1 = np.einsum("ki,ij,kj->k", xi1, costs[0].Q, xi1) + np.einsum("ki,ij,kj->k", u1, costs[0].R, u1)
    q2 = np.einsum("ki,ij,kj->k", xi2, costs[1].Q, xi2) + np.einsum("ki,ij,kj->k", u2, costs[1].R, u2)
    e = np.linalg.norm(xi1[:, :3], axis=1)
    late = t >= 10.0
    ay = np.abs(yaw_err)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x * x))) if len(x) else float("nan")

    return FlightMetrics(
        J1=float(q1.sum() * dt / T),
        J2=float(q2.sum() * dt / T),
        rms_pos=rms(e),
        max_pos=float(e.max()),
        rms_pos_after_10s=rms(e[late]),
        max_pos_after_10s=float(e[late].max()) if late.any() else float("nan"),
        rms_yaw=rms(ay),
        max_yaw=float(ay.max()),
        rms_yaw_after_10s=rms(ay[late]),
        duration=T,
    )
