"""Autopilot dialects: how each autopilot is asked for offboard control, hold and land, and what it
accepts. One small class per autopilot; the control loop only calls these members.

Every dialect also says whether its estimator's velocity should be made consistent with its position
(``velocity_bandwidth``) and whether its stamps are the samples' instants (``stamped_samples``): both
on for the real autopilots, off for our SITL.

- :class:`PX4` — OFFBOARD (custom main mode 6) after > 2 Hz of setpoints for 1 s; HOLD = AUTO.LOITER;
  attitude + normalised thrust (SET_ATTITUDE_TARGET); hover thrust from MPC_THR_HOVER.
- :class:`UavSim` — our SITL: PX4's rules plus the torque path (SET_ACTUATOR_CONTROL_TARGET) and the
  airframe in parameters (UAV_THR_MAX, UAV_TRQ_MAX_R/P/Y).
- :class:`ArduPilot` — Copter GUIDED_NOGPS (20) with GUID_OPTIONS bit 3 so SET_ATTITUDE_TARGET
  thrust means thrust; hover thrust from MOT_THST_HOVER; on exit LAND (BRAKE and LOITER need a
  position estimate that a GUIDED_NOGPS flight may not have).

What a dead companion leaves (``failsafe_changes``): PX4 takes over by itself (its offboard-loss
failsafe: COM_OF_LOSS_T, COM_OBL_RC_ACT; stock it lands), so nothing is set there. ArduCopter in
GUIDED_NOGPS only levels after GUID_TIMEOUT and drifts; its GCS failsafe (off by default) lands it
when the heartbeat of system SYSID_MYGCS stops: the companion makes that its own heartbeat
(docs/reliability.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2


@dataclass(frozen=True)
class ParamChange:
    """A parameter the companion sets for the flight (and restores at a clean exit): ``old`` as the
    vehicle had it, ``new`` as set, ``why`` in words."""

    name: str
    old: float
    new: float
    why: str


@dataclass(frozen=True)
class Dialect:
    """What differs between autopilots (defaults: PX4)."""

    name: str = "px4"
    takes_torque: bool = False
    hover_param: str = "MPC_THR_HOVER"
    params: tuple[str, ...] = ("MPC_THR_HOVER",)
    # [rad/s] fly on a velocity made consistent with the position below this bandwidth
    # (controller.consistent_velocity): the autopilots' estimators correct their output position and
    # velocity separately, and the two disagree by tenths of a m/s (measured on both SITLs)
    velocity_bandwidth: float | None = 20.0
    # the telemetry's stamps are the instants its samples were taken (the estimator's own clock: PX4
    # sends them 8 and 12 ms apart when asked for 100 Hz), so the learners build windows by time
    stamped_samples: bool = True
    # SYS_STATUS's pre-arm bit: PX4 (and our SITL) set it only in health, once the vehicle may arm, so its
    # absence there means "not ready"; ArduPilot marks it present when it reports it at all
    prearm_health_only: bool = True

    def offboard_custom(self) -> tuple[int, int, int]:
        """DO_SET_MODE (param1 base mode, param2, param3) for offboard control."""
        return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)

    def hold_custom(self) -> tuple[int, int, int]:
        return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)

    def land_custom(self) -> tuple[int, int, int]:
        return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6)

    def in_offboard(self, hb: mavlink2.MAVLink_message) -> bool:
        return (hb.custom_mode >> 16) & 0xFF == 6

    def setup_params(self) -> list[tuple[str, float]]:
        """Parameters to set before flying."""
        return []

    def failsafe_changes(self, params: dict[str, float], sysid: int) -> list[ParamChange]:
        """What to set so that the autopilot takes over when this companion (system ``sysid``) dies,
        from the vehicle's ``params`` as read; PX4 needs nothing (see the module's docstring)."""
        return []


@dataclass(frozen=True)
class PX4(Dialect):
    pass


@dataclass(frozen=True)
class UavSim(Dialect):
    name: str = "uav-sitl"
    takes_torque: bool = True
    velocity_bandwidth: float | None = None  # our SITL's velocity and position are the same plant's
    stamped_samples: bool = False  # our SITL samples every period; its sensor model jitters the stamps
    params: tuple[str, ...] = ("MPC_THR_HOVER", "UAV_THR_MAX", "UAV_TRQ_MAX_R", "UAV_TRQ_MAX_P", "UAV_TRQ_MAX_Y",
                               "UAV_MASS")


COPTER_GUIDED_NOGPS = 20
COPTER_LAND = 9
ARDUPILOT_FAILSAFE = ("SYSID_MYGCS", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT")
FS_GCS_LAND = 5  # FS_GCS_ENABLE: LAND (ArduCopter/Parameters.cpp @Values)
FS_GCS_TIMEOUT_MIN = 2.0  # [s] FS_GCS_TIMEOUT's @Range 2 120


@dataclass(frozen=True)
class ArduPilot(Dialect):
    name: str = "ardupilot"
    prearm_health_only: bool = False
    hover_param: str = "MOT_THST_HOVER"
    params: tuple[str, ...] = ("MOT_THST_HOVER", "GUID_OPTIONS", *ARDUPILOT_FAILSAFE)

    def offboard_custom(self) -> tuple[int, int, int]:
        return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED_NOGPS, 0)

    def hold_custom(self) -> tuple[int, int, int]:
        # BRAKE and LOITER need a position estimate, which a GUIDED_NOGPS flight may not have: land
        return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_LAND, 0)

    def land_custom(self) -> tuple[int, int, int]:
        return (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_LAND, 0)

    def in_offboard(self, hb: mavlink2.MAVLink_message) -> bool:
        return hb.custom_mode == COPTER_GUIDED_NOGPS

    def setup_params(self) -> list[tuple[str, float]]:
        # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate
        return [("GUID_OPTIONS", 8.0)]

    def failsafe_changes(self, params: dict[str, float], sysid: int) -> list[ParamChange]:
        # ArduCopter 5a54d9a2, events.cpp failsafe_gcs_check (3 Hz): once a heartbeat of SYSID_MYGCS has
        # been seen, FS_GCS_TIMEOUT without one takes FS_GCS_ENABLE's action (armed, not landed, not in a
        # pilot mode: GUIDED_NOGPS is an autopilot mode). An action the user chose is kept.
        out = []
        if int(params["SYSID_MYGCS"]) != sysid:
            out.append(ParamChange("SYSID_MYGCS", params["SYSID_MYGCS"], float(sysid),
                                   "its GCS failsafe watches this companion's heartbeat"))
        if int(params["FS_GCS_ENABLE"]) == 0:
            out.append(ParamChange("FS_GCS_ENABLE", params["FS_GCS_ENABLE"], float(FS_GCS_LAND),
                                   "on losing it the vehicle lands"))
        if params["FS_GCS_TIMEOUT"] > FS_GCS_TIMEOUT_MIN:
            out.append(ParamChange("FS_GCS_TIMEOUT", params["FS_GCS_TIMEOUT"], FS_GCS_TIMEOUT_MIN,
                                   "after 2 s, the least it takes"))
        return out


def detect(hb: mavlink2.MAVLink_message, params: dict[str, float]) -> Dialect:
    """The dialect of a vehicle from its HEARTBEAT (and parameters it answered)."""
    if hb.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilot()
    if hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return UavSim() if "UAV_THR_MAX" in params else PX4()
    return PX4()
