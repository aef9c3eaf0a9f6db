"""The vehicle's MAVLink parameters (PARAM_REQUEST_LIST / _READ / PARAM_SET / PARAM_VALUE).

Each firmware personality has its own table (:mod:`sitl_sim.firmware`). PX4's: PX4 names where PX4
has the parameter (REAL32, or INT32 where PX4's is), ``UAV_*`` for this SITL's own. Read-only entries (the airframe) answer
a PARAM_SET with their unchanged value, which is how both autopilots signal a refusal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_sim.vehicle import VehicleParams

REAL32, INT8, INT16, INT32 = 9, 2, 4, 6  # MAV_PARAM_TYPE


@dataclass
class Param:
    """One parameter: id (≤ 16 chars), value, whether PARAM_SET may change it, and its valid range."""

    name: str
    value: float
    writable: bool
    minimum: float
    maximum: float
    description: str
    ptype: int = REAL32  # MAV_PARAM_TYPE on the wire
    integer: bool = False  # only whole values (ArduPilot's INT8/16/32 parameters)
    #: the values this SITL models where it models fewer than the firmware's range (None: all of it)
    choices: tuple[int, ...] | None = None


class ParamTable:
    """Ordered parameter table with validated writes."""

    def __init__(self, params: list[Param]) -> None:
        self._params = {p.name: p for p in params}
        self._order = [p.name for p in params]

    @classmethod
    def for_vehicle(cls, vehicle: VehicleParams, control_period: float, airframe: bool = True) -> "ParamTable":
        """PX4's table, and this SITL's airframe as UAV_* (``airframe=False``: without them, as stock PX4
        shows itself, and with PX4's default MPC_THR_HOVER 0.5 instead of the airframe's true hover thrust)."""
        tmax = vehicle.torque_max
        own = [
            Param("UAV_MASS", vehicle.body.mass, False, 0.0, math.inf, "vehicle mass [kg]"),
            Param("UAV_THR_MAX", vehicle.thrust_max, False, 0.0, math.inf, "thrust at 1.0 [N]"),
            Param("UAV_TRQ_MAX_R", float(tmax[0]), False, 0.0, math.inf, "roll torque at 1.0 [N m]"),
            Param("UAV_TRQ_MAX_P", float(tmax[1]), False, 0.0, math.inf, "pitch torque at 1.0 [N m]"),
            Param("UAV_TRQ_MAX_Y", float(tmax[2]), False, 0.0, math.inf, "yaw torque at 1.0 [N m]"),
            Param("UAV_GRAVITY", vehicle.body.gravity, False, 0.0, math.inf, "gravity [m/s^2]"),
            Param("UAV_CTRL_DT", control_period, False, 0.0, math.inf, "control period [s]"),
        ]
        return cls(
            [
                Param("MPC_THR_HOVER", vehicle.hover_thrust if airframe else 0.5, False, 0.0, 1.0,
                      "normalised hover thrust" + ("" if airframe else " (PX4's default, not the airframe's)")),
                Param("COM_OF_LOSS_T", 1.0, True, 0.05, 60.0, "offboard loss time-out [s]"),
                Param("COM_DISARM_LAND", 2.0, True, 0.0, 20.0, "auto-disarm delay after landing [s]"),
                Param("MPC_LAND_SPEED", vehicle.autopilot.land_speed, True, 0.1, 3.0, "landing speed [m/s]"),
                Param("LNDMC_TRIG_TIME", 1.0, True, 0.1, 10.0, "land detector: time on the ground until landed [s]"),
                Param("COM_OBL_RC_ACT", 0, True, 0, 7, "offboard loss action: 0 position mode, 1 altitude mode "
                      "(without sticks PX4 descends in both), 4 land, 5 hold, 7 disarm", INT32, integer=True,
                      choices=(0, 1, 4, 5, 7)),
                Param("NAV_DLL_ACT", 0, True, 0, 6, "data link loss action (0: none)", INT32, integer=True),
            ] + (own if airframe else [])
        )

    def __len__(self) -> int:
        return len(self._order)

    def __getitem__(self, name: str) -> float:
        return self._params[name].value

    def names(self) -> list[str]:
        return list(self._order)

    def index(self, name: str) -> int:
        return self._order.index(name)

    def by_index(self, i: int) -> Param | None:
        return self._params[self._order[i]] if 0 <= i < len(self._order) else None

    def get(self, name: str) -> Param | None:
        return self._params.get(name)

    def set(self, name: str, value: float) -> tuple[bool, str]:
        """Try to set; returns (accepted, reason)."""
        p = self._params.get(name)
        if p is None:
            return False, f"unknown parameter {name}"
        if not p.writable:
            return False, f"{name} is read-only (from the vehicle file)"
        if not math.isfinite(value) or not p.minimum <= value <= p.maximum:
            return False, f"{name}={value} outside [{p.minimum:g}, {p.maximum:g}]"
        if p.integer and value != round(value):
            return False, f"{name} takes whole numbers, got {value}"
        if p.choices is not None and int(value) not in p.choices:
            return False, f"{name}={value:g}: only {','.join(map(str, p.choices))}"  # fits a STATUSTEXT
        p.value = float(value)
        return True, ""
