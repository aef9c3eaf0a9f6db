"""Autopilot personalities of ``uav-sitl --firmware NAME``: the same plants underneath, each
firmware's rules and wire behaviour in one module behind :class:`~sitl_sim.firmware.base.Firmware`
(as ``bridge/dialects.py`` holds the companion's side). A third autopilot is one new module here.

- :mod:`sitl_sim.firmware.px4` — PX4 (the default): OFFBOARD, telemetry unasked, our torque path.
- :mod:`sitl_sim.firmware.ardupilot` — ArduCopter: GUIDED_NOGPS, streams only when asked, a
  readiness phase, SET_ATTITUDE_TARGET by GUID_OPTIONS, GUID_TIMEOUT.
"""

from __future__ import annotations

from sitl_sim.firmware.base import Firmware, Streams
from sitl_sim.vehicle import VehicleParams

FIRMWARES = ("px4", "ardupilot")


def make_firmware(name: str, vehicle: VehicleParams, control_period: float, ready_time: float | None = None,
                  stock_params: bool = False) -> Firmware:
    """The personality ``name`` for ``vehicle``; ``ready_time`` [s of simulated time] until it may arm (None:
    its default: ArduPilot 2 s, PX4 0 s); ``stock_params`` (PX4): without this SITL's airframe parameters
    (UAV_*), so a companion takes it for stock PX4 (ArduPilot has none)."""
    if name == "px4":
        from sitl_sim.firmware.px4 import PX4
        from sitl_sim.params import ParamTable

        return PX4(vehicle, ParamTable.for_vehicle(vehicle, control_period, airframe=not stock_params), control_period,
                   **({} if ready_time is None else {"ready_time": ready_time}))
    if name == "ardupilot":
        from sitl_sim.firmware.ardupilot import ArduCopter

        return ArduCopter(vehicle, control_period, **({} if ready_time is None else {"ready_time": ready_time}))
    raise ValueError(f"unknown firmware {name!r}: choose one of {', '.join(FIRMWARES)}")


__all__ = ["FIRMWARES", "Firmware", "Streams", "make_firmware"]
