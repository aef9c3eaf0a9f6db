"""MAVLink telemetry (NED/FRD) -> the controller's :class:`controller.tracking.Telemetry` (ENU/FLU).

The conversion happens here, at the boundary, through :mod:`controller.frames` only.
"""

from __future__ import annotations

import numpy as np

from controller import frames
from controller.tracking import Telemetry


def _three(v) -> list[float] | np.ndarray:  # noqa: ANN001
    """A message's three fields as they came (the frames' fast path for lists), or an array."""
    return v if type(v) is list else np.asarray(v, dtype=float)


def telemetry_from_ned(
    t: float, pos_ned: np.ndarray, vel_ned: np.ndarray, euler_ned: np.ndarray, rates_frd: np.ndarray
) -> Telemetry:
    """LOCAL_POSITION_NED (x, y, z, vx, vy, vz) and ATTITUDE (roll, pitch, yaw, body rates) -> ENU/FLU."""
    return Telemetry(
        t=float(t),
        position=frames.ned_to_enu(_three(pos_ned)),
        velocity=frames.ned_to_enu(_three(vel_ned)),
        euler=frames.euler_ned_frd_to_enu_flu(_three(euler_ned)),
        body_rates=frames.frd_to_flu(_three(rates_frd)),
    )
