"""MAVLink telemetry (NED/FRD) -> the controller's :class:`controller.tracking.Telemetry` (ENU/FLU).

The conversion happens here, at the boundary, through :mod:`controller.frames` only.
"""

from __future__ import annotations

import numpy as np

from controller import frames
from controller.tracking import Telemetry


def telemetry_from_ned(
    t: float, pos_ned: np.ndarray, vel_ned: np.ndarray, euler_ned: np.ndarray, rates_frd: np.ndarray
) -> Telemetry:
    """LOCAL_POSITION_NED (x, y, z, vx, vy, vz) and ATTITUDE (roll, pitch, yaw, body rates) -> ENU/FLU."""
    return Telemetry(
        t=float(t),
        position=frames.ned_to_enu(np.asarray(pos_ned, dtype=float)),
        velocity=frames.ned_to_enu(np.asarray(vel_ned, dtype=float)),
        euler=frames.euler_ned_frd_to_enu_flu(np.asarray(euler_ned, dtype=float)),
        body_rates=frames.frd_to_flu(np.asarray(rates_frd, dtype=float)),
    )
