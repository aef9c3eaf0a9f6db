"""ArduCopter's personality (``uav-sitl --firmware ardupilot``), as ArduCopter shows itself to a MAVLink
client (read from ArduPilot's source, master of 2025; measured against ArduCopter SITL 5a54d9a2 in
docs/conformance/ardupilot-5a54d9a2.json):

- HEARTBEAT autopilot ARDUPILOTMEGA, Copter's custom modes (STABILIZE 0 at boot, ALT_HOLD, GUIDED,
  LOITER, LAND, BRAKE, GUIDED_NOGPS 20); base_mode 81 disarmed, 209 armed, +8 while its horizontal
  position controller runs; system_status BOOT until initialised, STANDBY while landed, ACTIVE.
- No telemetry until asked: SET_MESSAGE_INTERVAL (ACK; DENIED for a message it does not have or an
  interval under 3 ms) and REQUEST_DATA_STREAM (EXTRA1 = ATTITUDE, POSITION = LOCAL_POSITION_NED,
  EXTENDED_STATUS = SYS_STATUS, EXTENDED_SYS_STATE; never acknowledged); LOCAL_POSITION_NED only once
  the estimator has an origin.
- A readiness phase (``ready_time`` of simulated time): "PreArm: ..." every 30 s, an arm attempt
  refused with FAILED and "Arm: ..."; modes that need a position refused once armed.
- SET_ATTITUDE_TARGET only in GUIDED / GUIDED_NOGPS; its type_mask rules (throttle ignored: hold;
  attitude ignored: rates; rate bits all or none); ``thrust`` as thrust when GUID_OPTIONS bit 3 is set
  (through the thrust curve of MOT_THST_EXPO and ATC_ANGLE_BOOST's 1/cos tilt), else as a climb rate
  (0.5 holds; WPNAV_SPEED_UP / _DN); after GUID_TIMEOUT without a target: level, hold altitude.
- LAND at LAND_SPEED (after a 4-s pause where a failsafe chose it), disarmed 1.5 s after touching down.
- The GCS failsafe (events.cpp's failsafe_gcs_check, off by default: FS_GCS_ENABLE 0): once a HEARTBEAT
  of system SYSID_MYGCS has been seen, FS_GCS_TIMEOUT without one takes FS_GCS_ENABLE's action when
  armed ("GCS Failsafe"): disarm on the ground; continue a landing with FS_OPTIONS bit 3, a pilot mode
  (STABILIZE, ALT_HOLD) with bit 4 (the default); else 5 LAND, 7 BRAKE (LAND without a position), and
  RTL, SmartRTL and DO_LAND_START (1-4, 6), which this SITL does not fly, as LAND with a warning. A
  heartbeat again: "GCS Failsafe Cleared", the mode stays.

Times are simulated seconds since boot; ENU/FLU inside, converted at the MAVLink boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from controller import frames
from sitl_sim import mavlink_vehicle as mv
from sitl_sim.autopilot import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_FAILED,
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
    OffboardSetpoint,
    StatusEvent,
    setpoint_command,
)
from sitl_sim.firmware.base import Firmware, Streams
from sitl_sim.params import INT8, INT16, INT32, REAL32, Param, ParamTable
from sitl_sim.plant import ActuatorCommand, ActuatorMode, VehicleState
from sitl_sim.position_control import PositionController
from sitl_sim.vehicle import VehicleParams

FORCE_ARM = (2989, 21196)  # COMPONENT_ARM_DISARM param2 that skips the checks
THRUST_AS_THRUST = 8  # GUID_OPTIONS bit 3
PREARM_PERIOD = 30.0  # [s] between "PreArm: ..." reports while not ready
INITIALISED_AT = 1.0  # [s] "ArduPilot Ready": HEARTBEAT system_status leaves BOOT
LANDED_FOR = 1.5  # [s] on the ground until LAND disarms: the land detector (1 s) and the spool-down (0.5 s)
LAND_PAUSE = 4.0  # [s] a failsafe's LAND holds before it descends (set_mode_land_with_pause, LAND_WITH_DELAY_MS)
GCS_FS_LAND, GCS_FS_BRAKE_OR_LAND = 5, 7  # FS_GCS_ENABLE's actions this SITL flies as ArduCopter does
FS_CONTINUE_LANDING, FS_CONTINUE_PILOT = 8, 16  # FS_OPTIONS bits 3 and 4
GCS_CHECK_PERIOD = 1.0 / 3.0  # [s] Copter::three_hz_loop runs failsafe_gcs_check
PILOT_MODES = (0, 2)  # STABILIZE, ALT_HOLD: the pilot modes of this SITL (not is_autopilot())
TRUE_THST_EXPO = 0.65  # the simulated motors' own thrust curve (what MOT_THST_EXPO should be)
MIN_INTERVAL_MS = 3.0  # SET_MESSAGE_INTERVAL below this: DENIED (SCHED_LOOP_RATE 400)


class CopterMode(IntEnum):
    """ArduCopter's custom_mode numbers (those this SITL flies; others are refused as unknown)."""

    STABILIZE = 0
    ALT_HOLD = 2
    GUIDED = 4
    LOITER = 5
    LAND = 9
    BRAKE = 17
    GUIDED_NOGPS = 20


NEEDS_POSITION = (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE)
NOT_ARMABLE = (CopterMode.LAND, CopterMode.BRAKE)
#: modes in which its horizontal position controller runs (HEARTBEAT's GUIDED_ENABLED bit)
POSITION_CONTROLLED = (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE, CopterMode.LAND)
ALL_MODE_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                  7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                  17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD",
                  23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}


def copter_params(vehicle: VehicleParams) -> ParamTable:
    """The parameters a companion reads or sets, with ArduCopter's names, types and defaults. Like
    ArduPilot, a PARAM_SET is not range-checked (values are clamped where they are used)."""
    inf = math.inf

    def p(name: str, value: float, ptype: int, what: str) -> Param:
        return Param(name, value, True, -inf, inf, what, ptype, integer=ptype != REAL32)

    return ParamTable([
        p("MOT_THST_HOVER", round(vehicle.hover_thrust, 4), REAL32, "hover throttle 0..1"),
        p("MOT_THST_EXPO", TRUE_THST_EXPO, REAL32, "thrust curve expo"),
        p("MOT_SPIN_MIN", 0.15, REAL32, "actuator at zero thrust"),
        p("MOT_SPIN_MAX", 0.95, REAL32, "actuator at full thrust"),
        p("ATC_ANGLE_BOOST", 1, INT8, "throttle / cos(tilt) in angle control"),
        p("GUID_OPTIONS", 0, INT32, "bit 3: SET_ATTITUDE_TARGET thrust is thrust"),
        p("GUID_TIMEOUT", 3.0, REAL32, "[s] without an attitude target: level, hold altitude"),
        p("WPNAV_SPEED_UP", 250.0, REAL32, "[cm/s] climb at thrust 1 (climb-rate meaning)"),
        p("WPNAV_SPEED_DN", 150.0, REAL32, "[cm/s] descent at thrust 0"),
        p("LAND_SPEED", 50, INT16, "[cm/s] final descent in LAND"),
        p("DISARM_DELAY", 10, INT8, "[s] auto-disarm after landing (other modes)"),
        p("FS_GCS_ENABLE", 0, INT8, "GCS failsafe action (0: none, 5: LAND, 7: BRAKE or LAND; 1-4, 6: LAND here)"),
        p("FS_GCS_TIMEOUT", 5.0, REAL32, "[s] without a heartbeat of SYSID_MYGCS before the GCS failsafe"),
        p("FS_OPTIONS", 16, INT32, "bit 3: continue landing; bit 4: continue pilot modes (GCS failsafe)"),
        p("SYSID_MYGCS", 255, INT16, "the system whose heartbeat the GCS failsafe watches"),
        p("ARMING_CHECK", 1, INT32, "pre-arm checks (1: all)"),
    ])


def thrust_curve(throttle: float, expo: float) -> float:
    """AP_Motors' linearisation: the actuator fraction (between spin min and max) for a thrust 0..1."""
    t = min(max(throttle, 0.0), 1.0)
    if abs(expo) < 1e-6:
        return t
    return ((expo - 1.0) + math.sqrt((1.0 - expo) ** 2 + 4.0 * expo * t)) / (2.0 * expo)


def motor_thrust(actuator: float, expo: float) -> float:
    """The simulated motors' thrust fraction for an actuator fraction: the curve's inverse (thrust ∝
    (1-e) a + e a²)."""
    a = min(max(actuator, 0.0), 1.0)
    return (1.0 - expo) * a + expo * a * a


@dataclass
class ArduCopter(Firmware):
    """ArduCopter's modes, arming and readiness, guided attitude control and landing."""

    vehicle: VehicleParams
    control_period: float = 0.01
    ready_time: float = 2.0  # [s] until the estimator has an origin (real SITL: 33 s; short for tests)
    armed: bool = False
    mode: CopterMode = CopterMode.STABILIZE
    events: list[StatusEvent] = field(default_factory=list)
    scenario_started_at: float | None = None
    failsafe_count: int = 0
    guided_timeouts: int = 0  # GUID_TIMEOUTs that levelled the vehicle (ArduPilot says nothing of them)
    gcs_failsafe: bool = False  # the GCS failsafe in force
    _gcs_seen: float | None = None  # [s] the last HEARTBEAT of SYSID_MYGCS (None: never; the failsafe waits)
    _land_pause_until: float = -math.inf  # [s] a failsafe's LAND holds until then
    _next_gcs_check: float = 0.0  # [s] the 3-Hz loop's next turn
    _t: float = 0.0
    _said_ready: bool = False
    _said_initialised: bool = False
    _last_prearm: float = -math.inf
    _target: OffboardSetpoint | None = None
    _target_t: float = -math.inf
    _use_thrust: bool = False
    _climb: float = 0.0  # [m/s] the climb-rate meaning's demand
    _alt_target: float | None = None  # [m, ENU z] the altitude the climb-rate controller holds
    _hold_target: np.ndarray | None = None
    _hold_yaw: float = 0.0
    _landed_since: float | None = None
    _vz_integ: float = 0.0

    name = "ardupilot"
    autopilot = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    def __post_init__(self) -> None:
        if not (self.ready_time >= 0 and math.isfinite(self.ready_time)):
            raise ValueError(f"ready_time must be >= 0 s, got {self.ready_time}")
        self.params = copter_params(self.vehicle)
        self.position_controller = PositionController(self.vehicle)
        wanted = (*mv.TELEMETRY, mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
        self.streams = Streams({m: None for m in wanted}, 1000.0 * self.control_period,
                               max_rate=1000.0 / MIN_INTERVAL_MS)

    # ------------------------------------------------------------------ state
    @property
    def mode_label(self) -> str:
        return self.mode.name

    @property
    def offboard(self) -> bool:
        return self.mode in (CopterMode.GUIDED_NOGPS, CopterMode.GUIDED)

    @property
    def landing(self) -> bool:
        return self.armed and self.mode is CopterMode.LAND

    @property
    def failsafe_text(self) -> str | None:
        return "GCS" if self.gcs_failsafe else None

    @property
    def state_key(self) -> tuple:
        return (self.armed, self.mode)

    def ready(self, t: float) -> bool:
        return t >= self.ready_time

    def _prearm_reason(self, t: float) -> str | None:
        if t < 0.5 * self.ready_time:
            return "AHRS: EKF3 not started"
        if t < self.ready_time:
            return "AHRS: waiting for home"
        return None

    # ------------------------------------------------------------------ the wire
    def heartbeat(self) -> mavlink2.MAVLink_heartbeat_message:
        base = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            if self.mode in POSITION_CONTROLLED and self.ready(self._t):
                base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        if self._t < INITIALISED_AT:
            status = mavlink2.MAV_STATE_BOOT
        elif self._landed_since is not None or not self.armed:
            status = mavlink2.MAV_STATE_STANDBY
        else:
            status = mavlink2.MAV_STATE_ACTIVE
        return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, self.autopilot, base, int(self.mode),
                                                  status, 3)

    def status_messages(self, errors_comm: int, load_permille: int, on_ground: bool) -> list[mavlink2.MAVLink_message]:
        """SYS_STATUS (pre-arm bit present, healthy once ready) and EXTENDED_SYS_STATE, where asked for
        (their stream; at the heartbeat's 1 Hz here)."""
        out: list[mavlink2.MAVLink_message] = []
        if self.streams.intervals.get(mavlink2.MAVLINK_MSG_ID_SYS_STATUS) is not None:
            out.append(mv.sys_status(errors_comm, load_permille, prearm_present=True, ready=self.ready(self._t),
                                     fence_health=True))
        if self.streams.intervals.get(mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE) is not None:
            out.append(mv.extended_sys_state(on_ground, self.landing))
        return out

    def set_message_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in self.streams.defaults:
            self.say(f"No ap_message for mavlink id ({msg_id})", SEV_INFO)
            return RESULT_DENIED
        if interval_us < -1 or 0 < interval_us < 1000.0 * MIN_INTERVAL_MS:
            if interval_us > 0:
                self.say(f"Requested rate for message ID {msg_id} too fast. Increase SCHED_LOOP_RATE", SEV_WARNING)
            return RESULT_DENIED
        self.streams.set_interval(msg_id, min(interval_us, 60e6))
        return RESULT_ACCEPTED

    def request_data_stream(self, group: int, rate_hz: float, start: bool) -> bool:
        if not math.isfinite(rate_hz):
            return True  # taken, and nothing done
        self.streams.set_group(group, rate_hz, start)
        return True

    def decode_setpoint(self, msg: mavlink2.MAVLink_message) -> OffboardSetpoint | str | None:
        """SET_ATTITUDE_TARGET by ArduCopter's rules, in GUIDED / GUIDED_NOGPS only (else ignored, as
        SET_ACTUATOR_CONTROL_TARGET always is). Non-finite fields are refused at the boundary (ours)."""
        if msg.get_msgId() != mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET or not self.offboard:
            return None
        q = [float(v) for v in msg.q]
        rates = [msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]
        if not mv.finite(msg.thrust, *q, *rates) or max(abs(r) for r in rates) > mv.MAX_BODY_RATE:
            return "SET_ATTITUDE_TARGET fields not finite or out of range"
        mask = int(msg.type_mask)
        stamp = int(msg.time_boot_ms)
        hold = OffboardSetpoint("hold", stamp)  # ModeGuided::init(true): leave angle control, hold
        if mask & mv.IGNORE_THRUST:
            return hold
        rate_bits = mask & 7
        if rate_bits not in (0, 7):
            return hold
        attitude = None
        if not mask & mv.IGNORE_ATTITUDE:
            n = math.sqrt(sum(v * v for v in q))
            if abs(n - 1.0) > 1e-3:
                return hold
            attitude = frames.quat_ned_frd_to_enu_flu(np.array(q) / n)
        body = frames.frd_to_flu(np.array(rates)) if rate_bits == 0 else np.zeros(3)
        use_thrust = bool(int(self.params["GUID_OPTIONS"]) & THRUST_AS_THRUST)
        if use_thrust:
            value = min(max(float(msg.thrust), -1.0), 1.0)
        else:
            t = min(max(float(msg.thrust), 0.0), 1.0)
            up, dn = self.params["WPNAV_SPEED_UP"] / 100.0, self.params["WPNAV_SPEED_DN"] / 100.0
            value = 0.0 if t == 0.5 else (t - 0.5) * 2.0 * up if t > 0.5 else -(0.5 - t) * 2.0 * dn
        return OffboardSetpoint("attitude", stamp, thrust=value if use_thrust else None, attitude=attitude,
                                rates=body if attitude is None else None,
                                climb_rate=None if use_thrust else value)

    def mode_from_command(self, base_mode: float, custom: float, custom_sub: float) -> object | None:
        return self.custom_mode_asked(base_mode, custom)

    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> object | None:
        return self.mode_from_command(base_mode, custom_mode, 0)

    # ------------------------------------------------------------------ commands
    def request_mode(self, t: float, mode: object | None, state: VehicleState) -> int:
        if mode is None:
            return RESULT_DENIED  # no CUSTOM_MODE flag
        number = int(mode)  # type: ignore[call-overload]
        if number not in CopterMode._value2member_map_:
            self.say(f"Mode change to {ALL_MODE_NAMES[number]} failed: not in this SITL" if number in ALL_MODE_NAMES
                     else f"No such mode {number}", SEV_WARNING)
            return RESULT_FAILED
        new = CopterMode(number)
        if self.armed and new in NEEDS_POSITION and not self.ready(t):
            self.say(f"Mode change to {new.name} failed: requires position", SEV_WARNING)
            return RESULT_FAILED
        self._enter(t, new, state)
        return RESULT_ACCEPTED

    def request_arm(self, t: float, arm: bool, force: bool, state: VehicleState) -> int:
        if arm:
            if self.armed:
                return RESULT_ACCEPTED
            if not force:
                why = self._prearm_reason(t)
                if why is None and self.mode in NOT_ARMABLE:
                    why = f"{self.mode.name.title()} mode not armable"
                if why is not None:
                    self.say(f"Arm: {why}", SEV_CRITICAL)
                    return RESULT_FAILED
            self.armed = True
            self.say("Arming motors")
            self.position_controller.reset()
            self._vz_integ = 0.0
            self._landed_since = None
            self._capture(state)
            self._target, self._target_t = None, -math.inf
            if self.scenario_started_at is None and self.offboard:
                self.scenario_started_at = t
            return RESULT_ACCEPTED
        if not self.armed:
            return RESULT_ACCEPTED
        if not (state.on_ground or force):
            return RESULT_FAILED
        self._disarm()
        return RESULT_ACCEPTED

    def on_heartbeat(self, t: float, sysid: int) -> None:
        if sysid == int(self.params["SYSID_MYGCS"]):
            self._gcs_seen = t

    def _gcs_failsafe_check(self, t: float, state: VehicleState) -> None:
        """Copter::failsafe_gcs_check and failsafe_gcs_on_event (ArduCopter/events.cpp), in its 3-Hz loop."""
        if t < self._next_gcs_check:
            return
        self._next_gcs_check = t + GCS_CHECK_PERIOD
        action = int(self.params["FS_GCS_ENABLE"])
        if action == 0 or self._gcs_seen is None:
            return
        lost = t - self._gcs_seen > self.params["FS_GCS_TIMEOUT"]
        if not lost:
            if self.gcs_failsafe:
                self.gcs_failsafe = False
                self.say("GCS Failsafe Cleared", SEV_WARNING)
            return
        if self.gcs_failsafe:
            return
        self.gcs_failsafe = True
        self.failsafe_count += 1
        options = int(self.params["FS_OPTIONS"])
        if not self.armed:
            self.say("GCS Failsafe", SEV_WARNING)
        elif state.on_ground:
            self.say("GCS Failsafe - Disarming", SEV_WARNING)
            self._disarm()
        elif self.mode is CopterMode.LAND and options & FS_CONTINUE_LANDING:
            self.say("GCS Failsafe - Continuing Landing", SEV_WARNING)
        elif int(self.mode) in PILOT_MODES and options & FS_CONTINUE_PILOT:
            self.say("GCS Failsafe - Continuing Pilot Control", SEV_WARNING)
        else:
            self.say("GCS Failsafe", SEV_WARNING)
            if action == GCS_FS_BRAKE_OR_LAND and self.ready(t):
                self._enter(t, CopterMode.BRAKE, state)
                return
            if action not in (GCS_FS_LAND, GCS_FS_BRAKE_OR_LAND):
                self.say(f"FS_GCS_ENABLE {action}: RTL, SmartRTL and DO_LAND_START are not in this SITL: LAND",
                         SEV_WARNING)
            elif action == GCS_FS_BRAKE_OR_LAND:
                self.say("Trying Land Mode", SEV_WARNING)
            self._enter(t, CopterMode.LAND, state)
            self._land_pause_until = t + LAND_PAUSE

    def land(self, t: float, state: VehicleState) -> int:
        self._enter(t, CopterMode.LAND, state)
        return RESULT_ACCEPTED

    def on_setpoint(self, t: float, sp: OffboardSetpoint) -> None:
        if sp.kind == "hold":
            self._target, self._use_thrust, self._climb = None, False, 0.0
            return
        use = sp.climb_rate is None
        if not use and self._use_thrust:
            self._alt_target = None  # from thrust to climb rate: the vertical controller starts where the vehicle is
            self._vz_integ = 0.0
        self._target, self._target_t, self._use_thrust = sp, t, use
        if not use:
            self._climb = float(sp.climb_rate)

    # ------------------------------------------------------------------ internals
    def _disarm(self) -> None:
        self.armed = False
        self._landed_since = None
        self.say("Disarming motors")

    def _capture(self, state: VehicleState) -> None:
        self._hold_target = state.position.copy()
        self._hold_yaw = float(state.euler[2])
        self._alt_target = float(state.position[2])

    def _enter(self, t: float, mode: CopterMode, state: VehicleState) -> None:
        self.mode = mode
        self._land_pause_until = -math.inf
        self._capture(state)
        self.position_controller.reset()
        self._target, self._target_t, self._use_thrust, self._climb = None, -math.inf, False, 0.0
        if self.scenario_started_at is None and self.armed and self.offboard:
            self.scenario_started_at = t

    def _throttle_to_thrust(self, throttle: float, tilt_cos: float) -> float:
        """[N] for a throttle 0..1: ATC_ANGLE_BOOST's 1/cos tilt (faded out past 60°), then MOT_THST_EXPO's
        curve onto the simulated motors."""
        if int(self.params["ATC_ANGLE_BOOST"]):
            c = max(tilt_cos, 0.5)
            throttle = throttle / c
        actuator = thrust_curve(throttle, self.params["MOT_THST_EXPO"])
        return motor_thrust(actuator, TRUE_THST_EXPO) * self.vehicle.thrust_max

    def _altitude_thrust(self, state: VehicleState, attitude: np.ndarray, dt: float) -> float:
        """[N] holding the climb-rate demand ``_climb`` (and the altitude it integrates) under ``attitude``."""
        g = self.vehicle.autopilot
        if self._alt_target is None:
            self._alt_target = float(state.position[2])
        self._alt_target += self._climb * dt
        v_sp = self._climb + g.position_p[2] * (self._alt_target - state.position[2])
        v_sp = float(np.clip(v_sp, -self.params["WPNAV_SPEED_DN"] / 100.0, self.params["WPNAV_SPEED_UP"] / 100.0))
        err = v_sp - float(state.velocity[2])
        if state.on_ground and v_sp <= 0:
            self._vz_integ = 0.0
            return 0.0
        self._vz_integ = float(np.clip(self._vz_integ + g.velocity_i[2] * err * dt, -3.0, 3.0))
        b = self.vehicle.body
        tilt_cos = float(frames.quaternion_to_rotation(attitude)[2, 2])
        vertical = b.mass * (b.gravity + g.velocity_p[2] * err + self._vz_integ)
        return float(min(max(vertical / max(tilt_cos, 0.5), 0.0), self.vehicle.thrust_max))

    def _level(self, state: VehicleState) -> np.ndarray:
        return frames.euler_to_quaternion(np.array([0.0, 0.0, self._hold_yaw]))

    # ------------------------------------------------------------------ the tick
    def update(self, t: float, state: VehicleState, dt: float) -> ActuatorCommand:
        self._t = t
        if not self._said_initialised and t >= INITIALISED_AT:
            self._said_initialised = True
            self.say("ArduPilot Ready")
        if not self._said_ready and self.ready(t):
            self._said_ready = True
            self.say("EKF3 IMU0 origin set")
            self.say("EKF3 IMU0 is using GPS")
        why = self._prearm_reason(t)
        if why is not None and not self.armed and t - self._last_prearm >= PREARM_PERIOD and t >= INITIALISED_AT:
            self._last_prearm = t
            self.say(f"PreArm: {why}", SEV_CRITICAL)
        self._gcs_failsafe_check(t, state)
        if not self.armed:
            return ActuatorCommand(ActuatorMode.IDLE)
        if state.on_ground:
            self._landed_since = t if self._landed_since is None else self._landed_since
        else:
            self._landed_since = None
        if self.mode is CopterMode.LAND and self._landed_since is not None and t - self._landed_since >= LANDED_FOR:
            self._disarm()
            return ActuatorCommand(ActuatorMode.IDLE)
        if self.mode in (CopterMode.GUIDED_NOGPS, CopterMode.GUIDED) and self._target is not None:
            return self._angle_control(t, state, dt)
        if self.mode is CopterMode.STABILIZE:  # no RC: zero throttle
            return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=0.0, attitude=state.quaternion.copy())
        if self.mode in (CopterMode.ALT_HOLD, CopterMode.GUIDED_NOGPS) or not self.ready(t):
            self._climb = -self.params["LAND_SPEED"] / 100.0 if self.mode is CopterMode.LAND else 0.0
            q = self._level(state)
            return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=self._altitude_thrust(state, q, dt), attitude=q)
        assert self._hold_target is not None
        if self.mode is CopterMode.LAND and t >= self._land_pause_until:
            high = state.position[2] - self._hold_target[2] > 10.0
            speed = (self.params["WPNAV_SPEED_DN"] if high else self.params["LAND_SPEED"]) / 100.0
            return self.position_controller.command(state, self._hold_target, self._hold_yaw, dt, descend_speed=speed)
        if state.on_ground:  # GUIDED / LOITER / BRAKE on the ground: no take-off without a demand
            return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=0.0, attitude=state.quaternion.copy())
        return self.position_controller.command(state, self._hold_target, self._hold_yaw, dt)

    def _angle_control(self, t: float, state: VehicleState, dt: float) -> ActuatorCommand:
        sp = self._target
        assert sp is not None
        if t - self._target_t > max(self.params["GUID_TIMEOUT"], 0.1):
            # no new target: level at the target's yaw, hold the altitude (thrust mode ends)
            self.guided_timeouts += 1
            yaw = float(frames.quaternion_to_euler(sp.attitude)[2]) if sp.attitude is not None else self._hold_yaw
            self._hold_yaw = yaw
            level = OffboardSetpoint("attitude", sp.stamp_ms, thrust=0.0, attitude=self._level(state))
            self._target, self._target_t, self._use_thrust, self._climb = level, math.inf, False, 0.0
            self._alt_target = float(state.position[2])
            sp = level
        attitude = sp.attitude if sp.attitude is not None else state.quaternion
        if self._use_thrust:
            tilt_cos = float(frames.quaternion_to_rotation(attitude)[2, 2])
            thrust = self._throttle_to_thrust(max(float(sp.thrust or 0.0), 0.0), tilt_cos)
        else:
            thrust = self._altitude_thrust(state, attitude, dt)
        if state.on_ground and thrust <= 0.0:
            return ActuatorCommand(ActuatorMode.ATTITUDE, thrust=0.0, attitude=state.quaternion.copy())
        return setpoint_command(sp, thrust, state)


