"""PX4's personality (``uav-sitl --firmware px4``, the default): flight modes as PX4's custom main and
sub modes, arming, the offboard rules (setpoints at > 2 Hz for 1 s before arming in OFFBOARD and before
OFFBOARD in flight; disarmed, OFFBOARD is taken without them, as the real PX4 SITL does), the
offboard-loss failsafe as PX4 takes it (after COM_OF_LOSS_T, the action of COM_OBL_RC_ACT: position
mode by default, altitude mode, land, hold or disarm), position and altitude mode as PX4 flies them
without manual control (there are no sticks here: its manual flight tasks cannot run, and it descends
level at MPC_LAND_SPEED, the mode unchanged), landing and the disarm after it, PX4's unasked telemetry
rates, and PX4's HEARTBEAT, SYS_STATUS and EVENTs (those it sends for arming, take-off, the failsafe,
the landing and the disarm; only the position fallback's failsafe event was measured).

Times are simulated seconds since boot. The latest offboard setpoint (already in ENU/FLU, converted
at the MAVLink boundary) or the vehicle's own position controller becomes the
:class:`ActuatorCommand` the plant holds over the next control period; sentences for STATUSTEXT
queue in ``events``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge.events import log_levels
from sitl_sim import mavlink_vehicle as mv
from sitl_sim.autopilot import (
    RESULT_ACCEPTED,
    RESULT_TEMPORARILY_REJECTED,
    RESULT_UNSUPPORTED,
    SEV_CRITICAL,
    SEV_WARNING,
    OffboardSetpoint,
    StatusEvent,
    setpoint_command,
)
from sitl_sim.firmware.base import Firmware, Streams
from sitl_sim.params import ParamTable
from sitl_sim.plant import ActuatorCommand, ActuatorMode, VehicleState
from sitl_sim.position_control import PositionController
from sitl_sim.vehicle import VehicleParams


class FlightMode(Enum):
    """PX4 flight modes as (main mode, sub mode) of the custom_mode field."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_READY = (4, 1)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def label(self) -> str:
        return {"AUTO_LOITER": "HOLD", "AUTO_LAND": "LAND"}.get(self.name, self.name)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "FlightMode | None":
        key = (main, sub if main == 4 else 0)
        return next((mode for mode in cls if mode.value == key), None)


SUPPORTED_MODES = (FlightMode.OFFBOARD, FlightMode.AUTO_LOITER, FlightMode.POSCTL, FlightMode.AUTO_LAND)

#: COM_OBL_RC_ACT -> the mode PX4 falls back to when offboard setpoints stop (None: it disarms), the words
#: for it, and PX4's failsafe_action_t for its EVENT; 2 (stabilized), 3 (return) and 6 (terminate) are
#: refused by the parameter table
OFFBOARD_LOSS_ACTIONS: dict[int, tuple[FlightMode | None, str, int]] = {
    0: (FlightMode.POSCTL, "position mode", 2),
    1: (FlightMode.ALTCTL, "altitude mode", 3),
    4: (FlightMode.AUTO_LAND, "landing", 7),
    5: (FlightMode.AUTO_LOITER, "holding", 5),
    7: (None, "disarming", 9),
}

#: [s] PX4's unasked telemetry intervals on the companion link (measured on its SITL,
#: docs/conformance/px4-752ecd3d.json): ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED
#: 30 Hz; HIGHRES_IMU (not measured: the record counts messages stamped in ms) every step
PX4_INTERVALS_MS = {
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1000.0 / 30.0,
    mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU: 0.0,
    # SIH's ground truth: sent on its GCS links at 25 Hz, on the companion's only when asked (HIL_STATE_QUATERNION)
    mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: None,
}


#: PX4's EVENTs for what this personality reports: (id, log_levels), measured on PX4 SITL 752ecd3d (the names
#: are its events/all_events.json's; docs/conformance/px4-752ecd3d.json has them in their steps)
EVENT_ARM_DENIED = (16910493, log_levels(2, 6))  # commander_arm_denied_resolve_failures: critical / info
EVENT_ARMED_BY = (26266355, log_levels(6, 6))  # commander_armed_by(arm_disarm_reason_t)
EVENT_TAKEOFF = (21054825, log_levels(6, 6))  # commander_takeoff_detected
EVENT_FAILSAFE = (31382480, log_levels(2, 4))  # commander_failsafe_enter_generic(uint32, failsafe_action_t)
EVENT_LANDING_DETECTED = (26622124, log_levels(6, 6))  # commander_landing_detected
EVENT_DISARMED_BY = (32794487, log_levels(6, 6))  # commander_disarmed_by(arm_disarm_reason_t)
EVENT_LANDING_HERE = (20099806, log_levels(6, 6))  # commander_landing_current_pos (NAV_LAND)
#: PX4's arm_disarm_reason_t values used here
REASON_EXTERNAL, REASON_LANDED, REASON_FAILSAFE = 4, 6, 14
#: commander_failsafe_enter_generic's first argument as measured with the position fallback (0x00060000)
FAILSAFE_ARG0 = bytes.fromhex("00000600")


class Failsafe(Enum):
    """Failsafe causes; the value is the start of the sentence a user reads (STATUSTEXT ≤ 50 chars)."""

    OFFBOARD_LOSS = "Failsafe: offboard lost"


@dataclass
class PX4(Firmware):
    """PX4's flight modes, arming, offboard rules and offboard-loss failsafe, on simulated time, and how
    PX4 says them on the wire (what uav-sitl always was: ``--firmware px4``, the default)."""

    vehicle: VehicleParams
    params: ParamTable
    control_period: float = 0.01
    armed: bool = False
    mode: FlightMode = FlightMode.AUTO_LOITER
    failsafe: Failsafe | None = None
    events: list[StatusEvent] = field(default_factory=list)
    #: EVENTs (id, log_levels, arguments) for the server to send, PX4's events protocol
    wire_events: list[tuple[int, int, bytes]] = field(default_factory=list)
    scenario_started_at: float | None = None
    landed: bool = True
    # offboard stream
    _stream_start: float = -math.inf
    _last_sp_time: float = -math.inf
    _last_attitude: OffboardSetpoint | None = None
    _last_attitude_t: float = -math.inf
    _last_actuator: OffboardSetpoint | None = None
    _last_actuator_t: float = -math.inf
    _thrust_norm: float = 0.0
    # hold / land
    _hold_target: np.ndarray | None = None
    _hold_yaw: float = 0.0
    _landed_since: float | None = None
    _touchdown: float | None = None  # [s] on the ground since, while landing
    _airborne: bool = False  # off the ground since it was armed (PX4's land detector needs a take-off first)
    failsafe_count: int = 0
    #: [s] simulated time until the preflight checks pass (the estimator's start): until then PX4 refuses to
    #: arm (TEMPORARILY_REJECTED), reports MAV_STATE_UNINIT and no pre-arm bit in health. 0: at once, the
    #: default, so every flight keeps its timing; the conformance record of ours uses 2 s
    ready_time: float = 0.0
    _t: float = 0.0

    name = "px4"
    autopilot = mavlink2.MAV_AUTOPILOT_PX4
    param_bytewise = True  # PX4's parameter manager copies an INT32's bytes into the float

    def __post_init__(self) -> None:
        if not (self.ready_time >= 0 and math.isfinite(self.ready_time)):
            raise ValueError(f"ready_time must be >= 0 s, got {self.ready_time}")
        self.position_controller = PositionController(self.vehicle)
        self._thrust_max = self.vehicle.thrust_max
        self._torque_max = self.vehicle.torque_max
        # PX4's rates until a client asks (uav-ctl asks for ATTITUDE and LOCAL_POSITION_NED at 100 Hz)
        self.streams = Streams(dict(PX4_INTERVALS_MS), 1000.0 * self.control_period)

    # ------------------------------------------------------------------ state
    @property
    def mode_label(self) -> str:
        return self.mode.label

    @property
    def offboard(self) -> bool:
        return self.mode is FlightMode.OFFBOARD

    @property
    def landing(self) -> bool:
        return self.armed and self.mode is FlightMode.AUTO_LAND

    @property
    def failsafe_text(self) -> str | None:
        return self.failsafe.value if self.failsafe else None

    @property
    def state_key(self) -> tuple:
        return (self.armed, self.mode, self.failsafe)

    # ------------------------------------------------------------------ inputs
    def on_setpoint(self, t: float, sp: OffboardSetpoint) -> None:
        """Record a valid offboard setpoint received at simulated time t [s]."""
        if t - self._last_sp_time >= 0.5:  # a gap of 0.5 s is not "> 2 Hz": the stream starts over
            self._stream_start = t
        self._last_sp_time = t
        if sp.kind == "actuator":
            self._last_actuator, self._last_actuator_t = sp, t
        else:
            self._last_attitude, self._last_attitude_t = sp, t
            if sp.thrust is not None:
                self._thrust_norm = sp.thrust

    def ready(self, t: float) -> bool:
        """The preflight checks pass (after ``ready_time`` of simulated time)."""
        return t >= self.ready_time

    def has_local_position(self, t: float) -> bool:
        """Always: PX4 SITL streams LOCAL_POSITION_NED from boot, before its checks pass (measured)."""
        return True

    def can_arm(self, t: float) -> bool:
        """Ready, and the mode's own requirement met (OFFBOARD: the setpoint stream)."""
        return self.ready(t) and (self.mode is not FlightMode.OFFBOARD or self.offboard_ready(t))

    def offboard_ready(self, t: float) -> bool:
        """PX4's rule: setpoints streamed at > 2 Hz (no gap over 0.5 s) for at least 1 s."""
        return t - self._last_sp_time < 0.5 and t - self._stream_start >= 1.0

    def request_mode(self, t: float, mode: FlightMode | None, state: VehicleState) -> int:
        """DO_SET_MODE / SET_MODE; returns a MAV_RESULT and says why on refusal."""
        if mode is None:
            self.say("Mode change denied: unknown mode", SEV_WARNING)
            return RESULT_UNSUPPORTED
        if mode not in SUPPORTED_MODES:
            self.say(f"{mode.label} not available: no RC in this SITL", SEV_WARNING)
            return RESULT_UNSUPPORTED
        # while disarmed PX4 takes the mode without a stream (measured on its SITL: ACCEPTED, main mode 6);
        # arming then needs the stream (request_arm), and so does switching to OFFBOARD in flight
        if mode is FlightMode.OFFBOARD and self.armed and not self.offboard_ready(t):
            self.say("Offboard denied: stream setpoints >2 Hz for 1 s", SEV_WARNING)
            return RESULT_TEMPORARILY_REJECTED
        self.failsafe = None  # a mode the user asks for ends any failsafe
        self._enter(t, mode, state)
        return RESULT_ACCEPTED

    def request_arm(self, t: float, arm: bool, force: bool, state: VehicleState) -> int:
        """COMPONENT_ARM_DISARM; returns a MAV_RESULT."""
        if arm:
            if self.armed:
                return RESULT_ACCEPTED
            if not self.ready(t) and not force:  # PX4 says why in an EVENT, not a STATUSTEXT (measured: none)
                self._event(EVENT_ARM_DENIED)
                return RESULT_TEMPORARILY_REJECTED
            if self.mode is FlightMode.OFFBOARD and not self.offboard_ready(t) and not force:
                self.say("Arming denied: no offboard setpoints", SEV_WARNING)
                return RESULT_TEMPORARILY_REJECTED
            self.armed = True
            self.position_controller.reset()
            self.say("Armed by external command")
            self._event(EVENT_ARMED_BY, bytes([REASON_EXTERNAL]))
            if self.mode in (FlightMode.AUTO_LOITER, FlightMode.POSCTL, FlightMode.ALTCTL):
                self._capture_hold(state)
            self._maybe_start_scenario(t)
            return RESULT_ACCEPTED
        if not self.armed:
            return RESULT_ACCEPTED
        if not (state.on_ground or self.landed) and not force:
            self.say("Disarming denied: not landed", SEV_WARNING)
            return RESULT_TEMPORARILY_REJECTED
        self._disarm("Disarmed by external command", REASON_EXTERNAL)
        return RESULT_ACCEPTED

    # ------------------------------------------------------------------ internals
    def _event(self, event: tuple[int, int], arguments: bytes = b"") -> None:
        """Queue one of PX4's EVENTs (the server numbers and sends it)."""
        self.wire_events.append((*event, arguments))

    def take_wire_events(self) -> list[tuple[int, int, bytes]]:
        if not self.wire_events:  # every step: no new list when there is nothing to send
            return self.wire_events
        out, self.wire_events = self.wire_events, []
        return out

    def _disarm(self, why: str, reason: int) -> None:
        self.armed = False
        self.failsafe = None
        self._landed_since = self._touchdown = None
        self.say(why)
        self._event(EVENT_DISARMED_BY, bytes([reason]))

    def _capture_hold(self, state: VehicleState) -> None:
        self._hold_target = state.position.copy()
        self._hold_yaw = float(state.euler[2])
        self.position_controller.reset()

    def _enter(self, t: float, mode: FlightMode, state: VehicleState) -> None:
        changed = mode is not self.mode
        if mode is FlightMode.OFFBOARD:
            self.failsafe = None
        if mode in (FlightMode.AUTO_LOITER, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.AUTO_LAND):
            self._capture_hold(state)
        self.mode = mode
        if changed:
            self.say(f"Mode: {mode.label}")
        self._maybe_start_scenario(t)

    def _maybe_start_scenario(self, t: float) -> None:
        if self.scenario_started_at is None and self.armed and self.mode is FlightMode.OFFBOARD:
            self.scenario_started_at = t
            self.say("Scenario clock started (armed in OFFBOARD)")

    # ------------------------------------------------------------------ the tick
    def update(self, t: float, state: VehicleState, dt: float) -> ActuatorCommand:
        """Supervise (failsafe, landing) and return the command for [t, t + dt]."""
        self._t = t
        self.landed = state.on_ground
        airborne = self.armed and (self._airborne or not state.on_ground)
        if airborne and not self._airborne:
            self._event(EVENT_TAKEOFF)
        self._airborne = airborne
        if self.armed and self.mode is FlightMode.OFFBOARD and t - self._last_sp_time > self.params["COM_OF_LOSS_T"]:
            self._offboard_lost(t, state)
        descending = self.mode in (FlightMode.POSCTL, FlightMode.ALTCTL) and self._airborne
        if self.armed and (self.mode is FlightMode.AUTO_LAND or descending) and state.on_ground:
            # PX4's land detector: on the ground for LNDMC_TRIG_TIME (its three stages), then the
            # disarm after COM_DISARM_LAND
            if self._touchdown is None:
                self._touchdown = t
            if self._landed_since is None and t - self._touchdown >= self.params["LNDMC_TRIG_TIME"]:
                self._landed_since = t
                self.say("Landing detected")
                self._event(EVENT_LANDING_DETECTED)
            elif self._landed_since is not None and t - self._landed_since >= self.params["COM_DISARM_LAND"]:
                in_failsafe = self.failsafe is not None
                self._disarm("Disarmed after landing", REASON_LANDED)
                if in_failsafe:
                    # PX4's failsafe flies over the mode the user chose, which it never changes; the disarm
                    # clears it, and the heartbeat shows OFFBOARD again (measured: main mode 6, UNINIT)
                    self.mode = FlightMode.OFFBOARD
        else:
            self._touchdown = self._landed_since = None
        if not self.armed:
            return ActuatorCommand(ActuatorMode.IDLE)
        if self.mode is FlightMode.OFFBOARD:
            return self._offboard_command(t, state, dt)
        if self._hold_target is None:
            self._capture_hold(state)
        assert self._hold_target is not None
        if self.mode is FlightMode.AUTO_LAND:
            return self.position_controller.command(
                state, self._hold_target, self._hold_yaw, dt, descend_speed=self.params["MPC_LAND_SPEED"]
            )
        if state.on_ground:  # armed on the ground in HOLD: idle, do not take off
            return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=0.0, attitude=state.quaternion.copy())
        if self.mode in (FlightMode.POSCTL, FlightMode.ALTCTL):
            # without manual control PX4's position and altitude tasks cannot run, and its flight mode
            # manager falls back to the Descend task: level, the heading kept, down at MPC_LAND_SPEED
            # (752ecd3d FlightModeManager.cpp, FlightTaskDescend.cpp; measured: 0.68 m/s, the mode POSCTL)
            return self.position_controller.command(state, self._hold_target, self._hold_yaw, dt,
                                                    descend_speed=self.params["MPC_LAND_SPEED"], level=True)
        return self.position_controller.command(state, self._hold_target, self._hold_yaw, dt)

    def _offboard_lost(self, t: float, state: VehicleState) -> None:
        """PX4's offboard-loss failsafe: COM_OBL_RC_ACT's mode (or a disarm), MAV_STATE_CRITICAL until the
        user asks for a mode or the vehicle disarms."""
        self.failsafe_count += 1
        mode, words, action = OFFBOARD_LOSS_ACTIONS[int(self.params["COM_OBL_RC_ACT"])]
        self.say(f"{Failsafe.OFFBOARD_LOSS.value}, {words}", SEV_CRITICAL)
        self._event(EVENT_FAILSAFE, FAILSAFE_ARG0 + bytes([action]))
        if mode is None:
            self._disarm("Disarmed by failsafe", REASON_FAILSAFE)
            return
        self._enter(t, mode, state)
        self.failsafe = Failsafe.OFFBOARD_LOSS

    def _offboard_command(self, t: float, state: VehicleState, dt: float) -> ActuatorCommand:
        fmax = self._thrust_max
        act = self._last_actuator
        if act is not None and t - self._last_actuator_t <= 0.1 and self._last_actuator_t >= self._last_attitude_t - 0.1:
            assert act.torque is not None and act.thrust is not None
            return ActuatorCommand(
                ActuatorMode.DIRECT, thrust=act.thrust * fmax, torque=act.torque * self._torque_max
            )
        sp = self._last_attitude
        if sp is None:
            return self.position_controller.command(state, state.position, float(state.euler[2]), dt)
        return setpoint_command(sp, self._thrust_norm * fmax, state)

    # ------------------------------------------------------------------ the wire
    def heartbeat(self) -> mavlink2.MAVLink_heartbeat_message:
        """HEARTBEAT as PX4 sends it: quadrotor, PX4 autopilot, custom mode, armed flag, state."""
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode is FlightMode.OFFBOARD or self.mode.value[0] == 4:  # PX4's auto_mode_flags
            base |= mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode is FlightMode.POSCTL:
            base |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode is FlightMode.ALTCTL:
            base |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.failsafe is not None:
            status = mavlink2.MAV_STATE_CRITICAL
        elif self.armed:
            status = mavlink2.MAV_STATE_ACTIVE
        elif self.can_arm(self._t):
            status = mavlink2.MAV_STATE_STANDBY
        else:  # as PX4 SITL reports it while it may not arm (before its checks pass; OFFBOARD without a stream)
            status = mavlink2.MAV_STATE_UNINIT
        return mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, self.mode.custom_mode, status, 3
        )

    def status_messages(self, errors_comm: int, load_permille: int, on_ground: bool) -> list[mavlink2.MAVLink_message]:
        """SYS_STATUS (the pre-arm bit only in health, once its checks pass, as measured on PX4 SITL,
        docs/conformance/px4-752ecd3d.json) and EXTENDED_SYS_STATE, with every heartbeat."""
        return [mv.sys_status(errors_comm, load_permille, prearm_present=False, ready=self.ready(self._t)),
                mv.extended_sys_state(on_ground, self.landing)]

    def decode_setpoint(self, msg: mavlink2.MAVLink_message) -> OffboardSetpoint | str | None:
        """PX4's SET_ATTITUDE_TARGET semantics (thrust normalised 0..1), and our torque path
        (SET_ACTUATOR_CONTROL_TARGET group 0)."""
        if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            return mv.decode_attitude_target(msg)
        return mv.decode_actuator_target(msg)

    def mode_from_command(self, base_mode: float, custom: float, custom_sub: float) -> FlightMode | None:
        """DO_SET_MODE params -> FlightMode (None if not a PX4 custom mode we know)."""
        main = self.custom_mode_asked(base_mode, custom)
        return None if main is None else FlightMode.from_px4(main, int(custom_sub) if mv.finite(custom_sub) else 0)

    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> FlightMode | None:
        return self.mode_from_command(base_mode, (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    def land(self, t: float, state: VehicleState) -> int:
        result = self.request_mode(t, FlightMode.AUTO_LAND, state)
        if result == RESULT_ACCEPTED:
            self._event(EVENT_LANDING_HERE)
        return result
