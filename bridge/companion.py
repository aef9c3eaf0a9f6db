"""The companion process: MAVLink telemetry -> ENU/FLU -> controller -> NED/FRD setpoints.

Phases (a small state machine, driven by each telemetry tick, never blocking it):

    CONNECT   wait for the vehicle's heartbeat (clear time-out), lock onto it, learn its dialect
              and ask for ATTITUDE and LOCAL_POSITION_NED at the rate wanted (bridge.streams)
    PARAMS    read the hover thrust and airframe parameters it has
    STREAM    stream neutral setpoints (hold the attitude, hover thrust) for > 1 s
    OFFBOARD  ask for offboard control (PX4/our SITL: OFFBOARD; ArduPilot: GUIDED_NOGPS)
    ARM       arm; the scenario clock starts at the tick the vehicle is armed in offboard
    FLY       the controller flies; setpoints are stamped with the telemetry's time_boot_ms
    DONE      leave the vehicle holding (HOLD/BRAKE) and say so

Each tick: ATTITUDE + LOCAL_POSITION_NED (same or newer stamps) -> bridge.telemetry (NED -> ENU)
-> controller.command -> SET_ACTUATOR_CONTROL_TARGET (torque path, where the vehicle takes it) and
SET_ATTITUDE_TARGET (q_r, normalised thrust), one datagram -> the log's frames -> controller.learn
(the learners' work while the vehicle steps) -> costs, log, Zenoh.

A refusal of the command it is waiting for stands only if no acceptance of that command follows
within ``ack_grace``: without signing, anyone using the companion's ids is answered as the companion.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from enum import Enum
from operator import attrgetter

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge.dialects import ArduPilot, Dialect, ParamChange, UavSim, detect
from bridge.link import LinkError, MavLink
from bridge.streams import NEEDED, RESULTS, RateMeter, StreamState, data_stream_requests, interval_command, log_stream_id
from bridge.telemetry import telemetry_from_ned
from controller import frames
from controller.consistent_velocity import ConsistentVelocity
from controller.gain_monitor import stage_cost
from controller.metrics import flight_metrics

#: period messages a vehicle sends whose fields the companion never reads (PX4's ATTITUDE_QUATERNION and
#: HIGHRES_IMU: attitude and position come from ATTITUDE and LOCAL_POSITION_NED; the log keeps their bytes)
UNREAD = frozenset({mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU})
#: the telemetry fields the control loop reads, each message's in one step
_ATTITUDE_FIELDS = attrgetter("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
_POSITION_FIELDS = attrgetter("x", "y", "z", "vx", "vy", "vz")
#: (position in _ATTITUDE_FIELDS, |limit| [rad]) of the angles: their MAVLink ranges (pitch ±pi/2, roll ±pi,
#: yaw ±pi or 0..2pi, which is wrapped), float32 rounding allowed
_ATTITUDE_LIMITS = ((0, math.pi + 1e-3), (1, math.pi / 2 + 1e-3), (2, 2 * math.pi + 1e-3))


class Phase(Enum):
    """Where the companion is; the value is the sentence a user reads."""

    CONNECT = "waiting for the vehicle's heartbeat"
    PARAMS = "reading parameters"
    STREAM = "streaming setpoints before asking for offboard"
    OFFBOARD = "asking for offboard control"
    ARM = "arming"
    FLY = "flying"
    DONE = "done"


class CompanionError(RuntimeError):
    """The flight cannot go on; the message says why and what to do."""


@dataclass
class CompanionConfig:
    """Settings of one companion session (SI units)."""

    duration: float = 150.0  # [s] of scenario time, then hold and exit
    attitude_loop: str = "auto"  # 'companion' (send torque), 'autopilot' (attitude only), 'auto'
    heartbeat_timeout: float = 10.0  # [s] wall, to find the vehicle
    telemetry_timeout: float = 0.5  # [s] wall without attitude/position: safe command, stop learning
    vehicle_silent_report: float = 1.0  # [s] wall without anything from the vehicle: say so, pause learning
    vehicle_lost_timeout: float = 5.0  # [s] wall of silence after which the flight ends (inf: wait for it)
    param_timeout: float = 5.0  # [s] wall
    telemetry_rate: float = 100.0  # [Hz] asked of ATTITUDE and LOCAL_POSITION_NED (bridge.streams)
    ready_timeout: float = 120.0  # [s] wall the vehicle may take to send both (an EKF origin, a GPS fix)
    stream_before_offboard: float = 1.2  # [s] of telemetry time (PX4 wants > 2 Hz for 1 s)
    hover_thrust: float | None = None  # normalised; None: read it from the vehicle
    mass: float = 2.33  # nominal [kg] for thrust normalisation when the vehicle has no UAV_THR_MAX
    gravity: float = 9.8
    thrust_max: float | None = None  # [N] at 1.0; None: from UAV_THR_MAX or hover thrust
    torque_max: tuple[float, float, float] | None = None  # [N m] at ±1.0
    progress: object = None  # callable(str) for status lines, or None
    log: object = None  # a bridge.mcap_log.FlightLog, or None
    zenoh: object = None  # a bridge.zenoh_telemetry.ZenohTelemetry, or None
    resume: bool = True  # after a failsafe took offboard control away: ask for it again
    arm_retry: float = 1.0  # [s] wall between arm attempts the vehicle refused (within ready_timeout)
    ack_grace: float = 0.1  # [s] wall a refusal of our pending command waits for an acceptance of it that
    #   contradicts it: without signing, a sender using our ids gets refusals addressed to us
    failsafe_setup: bool = True  # set what makes the autopilot take over if we die (Dialect.failsafe_changes)
    velocity_bandwidth: float | None = None  # [rad/s] fly on a velocity consistent with the position
    #   (controller.consistent_velocity) below this bandwidth; None: the dialect's choice; 0: off
    #: (MAVLink message name, Hz) asked of the vehicle for the log alone (e.g. PX4 SIH's ground truth,
    #: HIL_STATE_QUATERNION, to judge its estimator afterwards): counted, never read by the controller
    log_streams: tuple[tuple[str, float], ...] = ()


@dataclass
class FlightRecord:
    """Per-tick records for the summary (ENU/FLU, SI)."""

    t: list[float] = field(default_factory=list)
    xi1: list[np.ndarray] = field(default_factory=list)
    xi2: list[np.ndarray] = field(default_factory=list)
    u1: list[np.ndarray] = field(default_factory=list)
    u2: list[np.ndarray] = field(default_factory=list)
    learned: list[tuple[bool, bool]] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)


class Companion:
    """One flight of ``controller`` through ``link`` (see the module docstring)."""

    def __init__(self, link: MavLink, controller, cfg: CompanionConfig) -> None:  # noqa: ANN001
        self.link, self.ctrl, self.cfg = link, controller, cfg
        # command() then learn() (the setpoints go out between them), where the controller's class has both
        # (looked up on the class: a wrapper delegating attributes must define both itself)
        self._split = all(callable(getattr(type(controller), name, None)) for name in ("command", "learn"))
        # work of the next period that needs no telemetry, done while the vehicle steps (see _fly_tick)
        self._prepare = getattr(controller, "prepare", None) if self._split else None
        self._last_stamp: int | None = None
        self.phase = Phase.CONNECT
        self.dialect: Dialect | None = None
        self.params: dict[str, float] = {}
        self.record = FlightRecord()
        self.ticks = 0
        self.telemetry_dropped = 0  # stale or out-of-order samples rejected
        self.telemetry_timeouts = 0
        self.unsafe_outputs = 0  # controller outputs that were not finite: a neutral command went instead
        self.learner_events: list[tuple[float, str]] = []  # (scenario time, what the learners did)
        self.statustext: deque[str] = deque(maxlen=1000)  # the vehicle's latest STATUSTEXTs (all are logged)
        self.failsafe_set: list[tuple[ParamChange, bool]] = []  # what _arrange_failsafe set, and whether restored
        self.streams: dict[int, StreamState] = {}  # what was asked of each needed message, what arrives
        self._meters = {mid: RateMeter() for mid in NEEDED}
        self.log_streams: dict[int, StreamState] = {}  # what was asked of each message for the log alone
        self._log_ids = {log_stream_id(name): (name, hz) for name, hz in cfg.log_streams}
        self.log_stream_counts: dict[int, int] = {mid: 0 for mid in self._log_ids}
        self._att = self._pos = None
        self._last_tick_ms = -1
        self._used = (-1, -1)  # [ms] the ATTITUDE and LOCAL_POSITION_NED stamps the last tick used
        self._stream_start_ms: int | None = None
        self._t0_ms: int | None = None
        self._pending: tuple[int, float] | None = None  # (command, wall deadline)
        self._refused: tuple[int, int, float] | None = None  # (command, result, wall time) waiting out ack_grace
        self.refusals_contradicted = 0  # refusals of a pending command followed by its acceptance (not ours)
        self._deferred = None  # telemetry tick waiting for the arm ACK
        self._arm_stamp: int | None = None  # [ms] the tick the (last) arm command went out at
        # [ms] the tick of an arm command that got no answer, and [s] when its wait ran out: the vehicle
        # may have armed on it (its ACK lost), so the scenario clock starts there, not at the retry,
        # unless a heartbeat since says disarmed
        self._arm_unanswered: tuple[int, float] | None = None
        self._last_rx = time.monotonic()
        self._last_tel = time.monotonic()
        self._last_hb_sent = 0.0
        self._last_hb_vt = -10**9  # [ms] the vehicle's clock at our last heartbeat
        self._safe = False
        self.exit_reason = ""
        self.wall_start = time.monotonic()
        self.flight_start: float | None = None  # [s] monotonic, the armed tick (the scenario clock's start)
        self.hb = None
        self._logged_iterations = [0, 0]
        self._att_wall = self._pos_wall = 0.0
        self._locked_at = time.monotonic()
        self._left_offboard = False
        self._vehicle_lost = False
        self._silent_reported = False
        self._ready_said = 0.0  # [s] since lock-on when "waiting for ..." was last said
        self.resumed = 0
        self.arm_refusals = 0
        self._arm_refused_since: float | None = None  # [s] monotonic, the first refusal
        self._arm_retry_at = 0.0  # [s] monotonic: no new arm command before this
        self._sys_status = None  # the vehicle's latest SYS_STATUS (its pre-arm state)
        self.hold_result = "not needed"
        self._jsum = [0.0, 0.0]
        self._published_iterations = [0, 0]
        self._velocity: ConsistentVelocity | None = None  # made at the start of the flight (the dialect decides)
        self._bias_sq = np.zeros(3)  # Σ b² of the consistent-velocity filter over the flight's ticks [m²/s²]
        if cfg.log is not None:
            link.tap = cfg.log.frames
        link.unread = UNREAD  # the vehicle's telemetry this companion never reads: checked, not decoded

    # ------------------------------------------------------------------ helpers
    def say(self, text: str) -> None:
        if self.cfg.progress is not None:
            self.cfg.progress(text)

    @property
    def torque_path(self) -> bool:
        if self.cfg.attitude_loop == "companion":
            return True
        if self.cfg.attitude_loop == "autopilot":
            return False
        return bool(self.dialect and self.dialect.takes_torque)

    def _target(self) -> tuple[int, int]:
        v = self.link.vehicle
        return (v.sysid, v.compid) if v else (1, 1)

    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.link.send(mavlink2.MAVLink_command_long_message(*self._target(), command, 0, *p))
        self._pending = (command, time.monotonic() + 1.0)

    def _heartbeat(self) -> None:
        """Ours at 1 Hz of wall time or of the vehicle's clock, whichever comes first: a vehicle in lockstep
        (its clock faster than the wall's) watches it on its own clock (ArduPilot's GCS failsafe)."""
        now = time.monotonic()
        vt = self._att.time_boot_ms if self._att is not None else None
        if now - self._last_hb_sent >= 1.0 or (vt is not None and abs(vt - self._last_hb_vt) >= 1000):
            self._last_hb_sent = now
            self._last_hb_vt = vt if vt is not None else self._last_hb_vt
            self.link.send(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3))

    # ------------------------------------------------------------------ setpoints
    def _thrust_norm(self, F: float) -> float:
        fmax = self.cfg.thrust_max
        if fmax is None:
            hover = self.cfg.hover_thrust if self.cfg.hover_thrust is not None else 0.5
            fmax = self.cfg.mass * self.cfg.gravity / hover
        return min(max(F / fmax, 0.0), 1.0)

    def _setpoints(self, stamp_ms: int, thrust_norm: float, euler_enu: np.ndarray, torque: np.ndarray | None) -> None:
        q = frames.euler_enu_flu_to_quat_ned_frd(*euler_enu)  # (floats: no array in between, the same bits)
        sys_, comp = self._target()
        items = []  # (message class, its constructor's arguments): packed without making the messages
        if torque is not None:
            tmax = self.cfg.torque_max or (1.0, 1.0, 1.0)
            # FLU -> FRD, normalised and clipped to -1..1, in floats (as numpy would, to the bit: a finite output)
            ctl = [min(max(v / float(m), -1.0), 1.0) for v, m in zip(frames.flu_to_frd_floats(*torque), tmax)]
            items.append((mavlink2.MAVLink_set_actuator_control_target_message,
                          (stamp_ms * 1000, 0, sys_, comp, [ctl[0], ctl[1], ctl[2], thrust_norm, 0, 0, 0, 0])))
        items.append((mavlink2.MAVLink_set_attitude_target_message,
                      (stamp_ms, sys_, comp, 0b00000111, q, 0.0, 0.0, 0.0, thrust_norm)))
        self.link.send_fields(items)

    def _neutral(self, stamp_ms: int, euler_enu: np.ndarray) -> None:
        hover = self.cfg.hover_thrust if self.cfg.hover_thrust is not None else 0.5
        self._setpoints(stamp_ms, hover, euler_enu, None)

    # ------------------------------------------------------------------ input
    def _fresh(self, last, msg, fields: attrgetter,  # noqa: ANN001
               limits: tuple[tuple[int, float], ...] = ()) -> bool:
        """A telemetry sample is used only if finite, within ``limits`` (|the k-th field| <= limit for each
        (k, limit), e.g. the MAVLink range of an angle) and not older than the last one (counted)."""
        values = fields(msg)
        if not all(map(math.isfinite, values)) or any(abs(values[k]) > lim for k, lim in limits):
            self.telemetry_dropped += 1
            return False
        if last is not None and msg.time_boot_ms < last.time_boot_ms:
            if last.time_boot_ms - msg.time_boot_ms > 1000 and self.phase is Phase.FLY:
                raise CompanionError("the vehicle's clock went back by more than 1 s: it rebooted; "
                                     "the flight cannot go on")
            self.telemetry_dropped += 1
            return False
        return True

    def _handle(self, msg) -> None:  # noqa: ANN001
        mid = msg.get_msgId()
        v = self.link.vehicle
        if v is not None and msg.get_srcComponent() != v.compid:
            return  # a camera, gimbal or companion of the same system: not the autopilot
        if mid in self.log_stream_counts:
            self.log_stream_counts[mid] += 1  # asked for the log alone (--log-stream): counted, not read
        if mid in UNREAD:
            return  # (their fields are never read; the log has their bytes)
        if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            self.hb = msg
            self._check_mode(msg)
        elif mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            # ATTITUDE angles are -pi..pi (pitch -pi/2..pi/2); a yaw of 0..2pi is taken too (it is wrapped)
            if self._fresh(self._att, msg, _ATTITUDE_FIELDS, _ATTITUDE_LIMITS):
                self._att = msg
                self._att_wall = time.monotonic()
                self._meters[mid].add(msg.time_boot_ms)
        elif mid == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if self._fresh(self._pos, msg, _POSITION_FIELDS):
                self._pos = msg
                self._pos_wall = time.monotonic()
                self._meters[mid].add(msg.time_boot_ms)
        elif mid == mavlink2.MAVLINK_MSG_ID_PARAM_VALUE:
            # thrust and torque are scaled by these: a non-finite value, a hover thrust outside (0, 1]
            # or a scale <= 0 would make setpoints NaN or out of range (or divide by zero); dropped, counted
            value = float(msg.param_value)
            hover = msg.param_id in ("MPC_THR_HOVER", "MOT_THST_HOVER")
            scale = msg.param_id in ("UAV_THR_MAX", "UAV_TRQ_MAX_R", "UAV_TRQ_MAX_P", "UAV_TRQ_MAX_Y", "UAV_MASS")
            if not math.isfinite(value) or (hover and not 0.0 < value <= 1.0) or (scale and not value > 0.0):
                self.telemetry_dropped += 1
            else:
                self.params[msg.param_id] = value
        elif mid == mavlink2.MAVLINK_MSG_ID_STATUSTEXT:
            self.statustext.append(msg.text)
            self.say(f"vehicle: {msg.text}")
        elif mid == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            self._sys_status = msg
        elif mid == mavlink2.MAVLINK_MSG_ID_COMMAND_ACK and self._pending and msg.command == self._pending[0]:
            mine = getattr(msg, "target_system", 0) in (0, self.link.mav.srcSystem)
            if not mine or msg.result == mavlink2.MAV_RESULT_IN_PROGRESS:  # not an answer yet
                return
            if msg.result == mavlink2.MAV_RESULT_ACCEPTED:
                if self._refused is not None:  # a refusal just before it was somebody else's
                    self.refusals_contradicted += 1
                    self._refused = None
                self._on_ack(msg.command, msg.result)
            elif self._refused is None:
                # final only if no acceptance follows within ack_grace (_settle_refusal): a sender that
                # uses our ids (no signing) gets refusals addressed to us, and ours may come right after
                self._refused = (msg.command, msg.result, time.monotonic())

    def _settle_refusal(self, now: float) -> None:
        """A refusal of the pending command stands once ack_grace has passed without its acceptance."""
        if self._refused is not None and now - self._refused[2] >= self.cfg.ack_grace:
            command, result, _ = self._refused
            self._refused = None
            self._on_ack(command, result)

    def _check_mode(self, hb) -> None:  # noqa: ANN001
        """(3) While flying, the vehicle must stay armed and in offboard; otherwise the flight ends.
        While arming, a heartbeat that says armed in offboard is the answer if the ACK was lost: the
        vehicle's scenario clock started when it armed, so the companion's starts at the tick the arm
        command went out, not at a retry seconds later."""
        if self.dialect is None:
            return
        armed = bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.phase is Phase.ARM:
            if not armed and self._arm_unanswered is not None and time.monotonic() > self._arm_unanswered[1]:
                self._arm_unanswered = None  # disarmed after that command's wait: it was not obeyed
            if armed and self.dialect.in_offboard(hb) and self._arm_stamp is not None:
                self._pending, self._deferred, self._refused = None, None, None
                resuming = self._t0_ms is not None
                armed_at = self._armed_at(self._arm_stamp)
                if not resuming:  # (resuming, the scenario clock runs on)
                    self._t0_ms = armed_at
                self.phase = Phase.FLY
                self.say("offboard control resumed (the vehicle's heartbeat says armed in offboard)" if resuming else
                         f"the vehicle's heartbeat says armed in offboard (its ACK was lost): scenario clock "
                         f"started at the arm command, {(self._last_tick_ms - self._t0_ms) / 1000.0:.2f} s ago")
                self._fly_tick(self._last_tick_ms, self._att, self._pos, time.monotonic())
            return
        if self.phase is not Phase.FLY:
            return
        if not armed or not self.dialect.in_offboard(hb):
            self._left_offboard = True

    def _armed_at(self, stamp: int) -> int:
        """[ms] the tick the vehicle armed at, ``stamp`` unless an earlier arm went unanswered (its ACK
        lost); that earlier one is used up."""
        earlier, self._arm_unanswered = self._arm_unanswered, None
        return earlier[0] if earlier is not None else stamp

    def _expire_pending(self, now: float) -> None:
        """A command unanswered for 1 s counts as FAILED. An arm that got no answer may have been obeyed
        (its ACK lost): its tick is kept for the scenario clock until a heartbeat says disarmed."""
        if not self._pending or now <= self._pending[1]:
            return
        if (self._pending[0] == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and self.phase is Phase.ARM
                and self._arm_unanswered is None and self._arm_stamp is not None):
            self._arm_unanswered = (self._arm_stamp, now)
        self._on_ack(self._pending[0], mavlink2.MAV_RESULT_FAILED)

    def _on_ack(self, command: int, result: int) -> None:
        self._pending, self._refused = None, None
        ok = result == mavlink2.MAV_RESULT_ACCEPTED
        if command == mavlink2.MAV_CMD_DO_SET_MODE and self.phase is Phase.OFFBOARD:
            if ok:
                self.phase = Phase.ARM
                self.say("offboard control granted; arming")
            else:
                self.say(f"offboard request refused (result {result}); streaming on and asking again")
                self._stream_start_ms = None
                self.phase = Phase.STREAM
        elif command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and self.phase is Phase.ARM:
            if ok:
                self._start_flight()
            else:
                now = time.monotonic()
                self.arm_refusals += 1
                if self._arm_refused_since is None:
                    self._arm_refused_since = now
                waited = now - self._arm_refused_since
                name = mavlink2.enums["MAV_RESULT"][result].name if result in mavlink2.enums["MAV_RESULT"] else result
                why = self.prearm_state()
                if waited > self.cfg.ready_timeout:
                    raise CompanionError(f"the vehicle refused to arm for {waited:.0f} s ({self.arm_refusals} attempts, "
                                         f"last {name}): {why or 'it gave no reason'}; fix that on the vehicle "
                                         "(--ready-timeout waits longer)")
                self.say(f"arming refused ({name}){': ' + why if why else ''}; retrying in {self.cfg.arm_retry:g} s "
                         f"({waited:.0f}/{self.cfg.ready_timeout:g} s)")
                self._arm_retry_at = now + self.cfg.arm_retry
                if self._deferred is not None:
                    tel_ms, euler = self._deferred
                    if tel_ms >= self._last_tick_ms:  # else newer ticks have sent their setpoints meanwhile
                        self._neutral(tel_ms, euler)
                    self._deferred = None

    # ------------------------------------------------------------------ the run
    def run(self) -> dict:
        """Fly to the end (or raise :class:`CompanionError`); returns the summary. Whatever ends the
        flight (the end, Ctrl-C, an error), the vehicle is asked to hold if offboard was requested."""
        try:
            self._connect()
            self._request_streams()
            self._read_params()
            self.phase = Phase.STREAM
            self._last_tel = time.monotonic()
            self.say(f"{self.dialect.name}: {Phase.STREAM.value}")
            while self.phase is not Phase.DONE:
                msgs = self.link.recv(0.05)
                now = time.monotonic()
                if msgs:
                    if self._silent_reported:
                        self._silent_reported = False
                        self.say("the vehicle is back")
                    self._last_rx = now
                elif now - self._last_rx > self.cfg.vehicle_silent_report and not self._silent_reported:
                    self._silent_reported = True
                    self.say(f"nothing from the vehicle for {self.cfg.vehicle_silent_report:g} s: learning paused, "
                             f"waiting up to {self.cfg.vehicle_lost_timeout:g} s")
                if not msgs and now - self._last_rx > self.cfg.vehicle_lost_timeout:
                    self._vehicle_lost = True  # nobody to ask for a hold: report at once
                    raise CompanionError(f"nothing from the vehicle for {self.cfg.vehicle_lost_timeout:g} s: "
                                         "it stopped or the link is down")
                for msg in msgs:
                    self._handle(msg)
                if self._left_offboard:
                    self._left_offboard = False
                    if not self.cfg.resume:
                        raise CompanionError("the vehicle left offboard control or disarmed during the flight "
                                             "(failsafe, RC or a ground station): learning stopped")
                    # a failsafe (e.g. a link blackout): stream again and ask for offboard control again;
                    # the scenario clock goes on, the learner's windows across the gap are dropped
                    self.resumed += 1
                    self.phase = Phase.STREAM
                    self._stream_start_ms = None
                    self._pending, self._refused = None, None
                    self._deferred = None
                    self.say("the vehicle left offboard control (failsafe?): streaming and asking for it again")
                if self._att is None or self._pos is None:
                    missing = [n for n, m in (("ATTITUDE", self._att), ("LOCAL_POSITION_NED", self._pos)) if m is None]
                    waited = now - self._locked_at
                    if waited > self.cfg.ready_timeout:
                        last = f"; its last words: {self.statustext[-1]!r}" if self.statustext else ""
                        raise CompanionError(f"the vehicle sent no {' and no '.join(missing)} in "
                                             f"{self.cfg.ready_timeout:g} s: without attitude and a local position "
                                             f"estimate there is nothing to control (an estimator without an origin "
                                             f"or a GPS fix sends no local position){last}; --ready-timeout waits longer")
                    if waited - self._ready_said >= 5.0:
                        self._ready_said = waited
                        self.say(f"waiting for {' and '.join(missing)} ({waited:.0f}/{self.cfg.ready_timeout:g} s; the "
                                 "vehicle's estimator is not ready yet)")
                self._heartbeat()
                self._maybe_tick(now)
                self.link.flush_taps()  # (a tick that flew handed its frames over already)
                self._settle_refusal(now)
                self._expire_pending(now)
        except KeyboardInterrupt:
            self.exit_reason = "interrupted"
            raise
        except CompanionError as exc:
            self.exit_reason = str(exc)
            raise
        finally:
            self._leave_safe()
            self._restore_failsafe()
        return self.summary()

    def _connect(self) -> None:
        self.say(Phase.CONNECT.value)
        end = time.monotonic() + self.cfg.heartbeat_timeout
        while self.link.vehicle is None:
            if time.monotonic() > end:
                raise CompanionError(f"no autopilot heartbeat within {self.cfg.heartbeat_timeout:g} s: is the vehicle "
                                     "running and sending to this address? (PX4 SITL: udpin:0.0.0.0:14540; "
                                     "ArduPilot SITL: tcp:127.0.0.1:5760)")
            for msg in self.link.recv(0.1):
                self._handle(msg)
            self._heartbeat()
        v = self.link.vehicle
        self._locked_at = time.monotonic()
        self.say(f"locked onto system {v.sysid} component {v.compid} (autopilot {v.autopilot})")

    STREAM_ATTEMPTS = 3  # transmissions of an unanswered SET_MESSAGE_INTERVAL (a lossy link loses some)
    STREAM_WAIT = 0.5  # [s] for each one's ACK

    def _request_streams(self) -> None:
        """Ask for each needed message at ``telemetry_rate`` with SET_MESSAGE_INTERVAL, one at a time
        (each ACK names only the command), sent again (confirmation 1, 2) while unanswered for
        ``STREAM_WAIT``; where it is refused or never answered, ask for its stream group with
        REQUEST_DATA_STREAM (never acknowledged). What arrives is measured and reported when offboard
        control is requested. (A lost request would leave the vehicle's own rate: PX4 sends
        LOCAL_POSITION_NED at 30 Hz unasked, and REQUEST_DATA_STREAM does not change it.)"""
        target = self._target()
        refused = False
        for mid, (name, _) in NEEDED.items():
            st = self.streams[mid] = self._ask_interval(target, mid, name, self.cfg.telemetry_rate)
            refused |= st.ack != "accepted"
        if refused:
            self.link.send(*data_stream_requests(target, self.cfg.telemetry_rate))
            for st in self.streams.values():
                st.fallback = st.ack != "accepted"
        self.say("streams asked: " + "; ".join(f"{st.name} {st.asked_hz:g} Hz, {st.request_text()}"
                                               for st in self.streams.values())
                 + ("; REQUEST_DATA_STREAM sent" if refused else ""))
        for mid, (name, hz) in self._log_ids.items():  # for the log alone: no fallback, the flight needs none
            st = self.log_streams[mid] = self._ask_interval(target, mid, name, hz)
            self.say(f"asked for the log alone: {name} {hz:g} Hz, SET_MESSAGE_INTERVAL "
                     f"{st.ack or 'not answered'}")

    def _ask_interval(self, target: tuple[int, int], mid: int, name: str, hz: float) -> StreamState:
        """SET_MESSAGE_INTERVAL for one message, sent again (confirmation 1, 2) while unanswered for
        ``STREAM_WAIT``; what the vehicle answered, in a :class:`StreamState`."""
        st = StreamState(name, hz)
        for attempt in range(self.STREAM_ATTEMPTS):
            if st.ack is not None:
                break
            self.link.send(interval_command(target, mid, hz, confirmation=attempt))
            st.sent += 1
            end = time.monotonic() + self.STREAM_WAIT
            while st.ack is None and time.monotonic() < end:
                for msg in self.link.recv(0.05):
                    if (msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_ACK
                            and msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
                            and getattr(msg, "target_system", 0) in (0, self.link.mav.srcSystem)):
                        st.ack = RESULTS.get(msg.result, f"result {msg.result}")
                    else:
                        self._handle(msg)  # no setpoints yet: a lockstep vehicle waits (same steps every run)
                self._heartbeat()
        return st

    def _report_streams(self) -> None:
        for mid, st in self.streams.items():
            st.measured_hz = self._meters[mid].rate_hz
            self.say(st.describe())

    def _read_params(self) -> None:
        self.phase = Phase.PARAMS
        # the dialect is known only from the answers, so ask for what either family may have
        ardupilot = self.link.vehicle.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
        names = ArduPilot().params if ardupilot else UavSim().params
        sys_, comp = self._target()
        end = time.monotonic() + self.cfg.param_timeout
        asked = 0.0
        first = 0.0
        while time.monotonic() < end:
            if time.monotonic() - asked > 0.3:
                asked = time.monotonic()
                for n in names:
                    if n not in self.params:
                        self.link.send(mavlink2.MAVLink_param_request_read_message(sys_, comp, n.encode(), -1))
            for msg in self.link.recv(0.05):
                self._handle(msg)
                if self._att is not None and self._pos is not None and self._att.time_boot_ms > self._last_tick_ms:
                    self._stream_tick()  # keep lockstep vehicles moving while parameters arrive
            if all(n in self.params for n in names):
                break
            if names[0] in self.params:
                first = first or time.monotonic()
                if time.monotonic() - first > 1.0:  # the rest are ours (UAV_*): a real PX4 has none of them
                    break
        self.dialect = detect(self.hb, self.params)
        hover_name = self.dialect.hover_param
        if self.cfg.hover_thrust is None and hover_name in self.params:
            self.cfg.hover_thrust = self.params[hover_name]
        if self.cfg.hover_thrust is None and self.cfg.thrust_max is None and "UAV_THR_MAX" not in self.params:
            raise CompanionError(f"the vehicle did not answer {hover_name}: thrust cannot be normalised; "
                                 "pass --hover-thrust (0..1)")
        if self.cfg.thrust_max is None and "UAV_THR_MAX" in self.params:
            self.cfg.thrust_max = self.params["UAV_THR_MAX"]
        if self.cfg.torque_max is None and all(f"UAV_TRQ_MAX_{a}" in self.params for a in "RPY"):
            self.cfg.torque_max = tuple(self.params[f"UAV_TRQ_MAX_{a}"] for a in "RPY")
        if self.torque_path and self.cfg.torque_max is None:
            raise CompanionError("the torque path needs the vehicle's torque scale (UAV_TRQ_MAX_R/P/Y); use "
                                 "--attitude-loop autopilot for an attitude-only autopilot")
        for name, bit in self.dialect.setup_params():
            current = self.params.get(name)
            if current is None or not math.isfinite(current):
                raise CompanionError(f"the vehicle did not answer {name}; it is needed to fly {self.dialect.name}")
            value = float(int(current) | int(bit))
            self.link.send(mavlink2.MAVLink_param_set_message(sys_, comp, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32))
        if self.cfg.failsafe_setup:
            self._arrange_failsafe()
        if self.stamped_samples() and hasattr(self.ctrl, "set_sample_times"):
            try:  # before arming: a learner that cannot take this autopilot's samples says so on the ground
                self.ctrl.set_sample_times(True)
            except ValueError as exc:
                raise CompanionError(f"{self.dialect.name} stamps its samples with its estimator's instants, and "
                                     f"the learner cannot take them ({exc}): fly --learner model-free, or a learner "
                                     "file whose model_free.estimator is \"ls\"") from None
        if not self.torque_path and getattr(self.ctrl, "learners", ()):
            # the attitude game's torque is not what flies: its data would not be its own
            from controller.learning.learner import LearnerStatus

            self.ctrl.learners[1].status = LearnerStatus.DISABLED
        self.say(f"dialect {self.dialect.name}; hover thrust {self.cfg.hover_thrust}; "
                 f"{'torque path (companion closes the attitude loop)' if self.torque_path else 'attitude setpoints (autopilot closes the attitude loop)'}")

    def _arrange_failsafe(self) -> None:
        """Set the dialect's failsafe parameters (the vehicle takes over when this companion dies), each
        confirmed by the vehicle's echo; said on the terminal with what a clean exit restores."""
        try:
            changes = self.dialect.failsafe_changes(self.params, self.link.mav.srcSystem)
        except KeyError as exc:
            raise CompanionError(f"the vehicle did not answer {exc.args[0]}: its failsafe for a dead companion cannot "
                                 "be arranged; --no-failsafe-setup flies without it (the vehicle is then on its own "
                                 "if uav-ctl dies)") from None
        if not changes:
            return
        unconfirmed = self._set_params([(c.name, c.new) for c in changes])
        if unconfirmed:
            self._set_params([(c.name, c.old) for c in changes])  # leave the vehicle as it was
            raise CompanionError(f"the vehicle did not confirm {', '.join(unconfirmed)}: its failsafe for a dead "
                                 "companion is not arranged; --no-failsafe-setup flies without it")
        self.failsafe_set = [(c, False) for c in changes]
        self.say(f"{self.dialect.name} takes over if uav-ctl dies: " + "; ".join(
            f"{c.name} {c.old:g} -> {c.new:g} ({c.why})" for c in changes)
            + " (restored at a clean exit; --no-failsafe-setup leaves them)")

    def _restore_failsafe(self) -> None:
        """Put back what :meth:`_arrange_failsafe` changed (a clean exit; the vehicle is asked to hold first)."""
        changes = [c for c, restored in self.failsafe_set if not restored]
        if not changes or self._vehicle_lost:
            if changes:
                self.say("the vehicle is lost: its failsafe parameters stay as set: " +
                         ", ".join(f"{c.name} {c.new:g} (was {c.old:g})" for c in changes))
            return
        try:
            unconfirmed = self._set_params([(c.name, c.old) for c in changes])
        except (OSError, LinkError):
            unconfirmed = [c.name for c in changes]
        restored = [c for c in changes if c.name not in unconfirmed]
        self.failsafe_set = [(c, c in restored) for c in changes]
        if restored:
            self.say("restored " + ", ".join(f"{c.name} {c.old:g}" for c in restored))
        if unconfirmed:
            self.say(f"the vehicle did not confirm {', '.join(unconfirmed)} restored: set "
                     + ", ".join(f"{c.name} {c.old:g}" for c in changes if c.name in unconfirmed) + " yourself")

    def _set_params(self, values: list[tuple[str, float]]) -> list[str]:
        """PARAM_SET each (name, value), sent again every 0.3 s until the vehicle's PARAM_VALUE echoes it
        (within param_timeout); returns the names it did not confirm."""
        sys_, comp = self._target()
        want = dict(values)
        for name in want:
            self.params.pop(name, None)
        def pending() -> list[str]:
            return [n for n, v in want.items() if not (n in self.params and abs(self.params[n] - v) <= 1e-6 * max(1.0, abs(v)))]

        end, sent = time.monotonic() + self.cfg.param_timeout, 0.0
        while time.monotonic() < end:
            todo = pending()
            if not todo:
                return []
            if time.monotonic() - sent > 0.3:
                sent = time.monotonic()
                for n in todo:
                    self.link.send(mavlink2.MAVLink_param_set_message(sys_, comp, n.encode(), want[n],
                                                                      mavlink2.MAV_PARAM_TYPE_REAL32))
            for msg in self.link.recv(0.05):
                self._handle(msg)
                if self.phase is Phase.PARAMS and self._att is not None and self._pos is not None \
                        and self._att.time_boot_ms > self._last_tick_ms:
                    self._stream_tick()  # keep lockstep vehicles moving while the parameters are set
            self._heartbeat()
        return pending()

    # ------------------------------------------------------------------ ticks
    def _stream_tick(self) -> None:
        att = self._att
        stamp = max(att.time_boot_ms, self._pos.time_boot_ms)
        self._last_tick_ms = stamp
        self._used = (att.time_boot_ms, self._pos.time_boot_ms)
        euler = frames.euler_ned_frd_to_enu_flu(np.array([att.roll, att.pitch, att.yaw]))
        self._neutral(stamp, euler)

    def _maybe_tick(self, now: float) -> None:
        att, pos = self._att, self._pos
        if att is None or pos is None:
            return
        stamp = max(att.time_boot_ms, pos.time_boot_ms)
        stale = now - min(self._att_wall, self._pos_wall) > self.cfg.telemetry_timeout
        # a tick needs a new sample of both: a vehicle that sends the two at their own instants (PX4) would
        # otherwise tick twice per period, once on a stale position and once on a stale attitude
        fresh = att.time_boot_ms > self._used[0] and pos.time_boot_ms > self._used[1]
        if stamp <= self._last_tick_ms or not fresh or stale:
            if (stale or now - self._last_tel > self.cfg.telemetry_timeout) and not self._safe:
                self._safe = True
                self.telemetry_timeouts += 1
                self.say(f"no telemetry for {self.cfg.telemetry_timeout:g} s: holding a safe command, learning paused")
            if self._safe and self.phase is Phase.FLY:
                euler = frames.euler_ned_frd_to_enu_flu(np.array([att.roll, att.pitch, att.yaw]))
                self._neutral(self._last_tick_ms, np.array([0.0, 0.0, euler[2]]))
            return
        if abs(att.time_boot_ms - pos.time_boot_ms) > 50:
            return  # wait until both samples describe (about) the same instant
        if self._safe:
            self._safe = False
            self.say("telemetry is back: resynchronised")
        self._last_tel = now
        self._last_tick_ms = stamp
        self._used = (att.time_boot_ms, pos.time_boot_ms)
        if self.phase is Phase.FLY:
            self._fly_tick(stamp, att, pos, now)
            return
        euler = frames.euler_ned_frd_to_enu_flu(np.array([att.roll, att.pitch, att.yaw]))
        if self.phase is Phase.STREAM:
            self._stream_start_ms = stamp if self._stream_start_ms is None else self._stream_start_ms
            self._neutral(stamp, euler)
            if (stamp - self._stream_start_ms) / 1000.0 >= self.cfg.stream_before_offboard and self._pending is None:
                self._report_streams()
                self.phase = Phase.OFFBOARD
                self.say(Phase.OFFBOARD.value)
                self._command(mavlink2.MAV_CMD_DO_SET_MODE, *self.dialect.offboard_custom())
        elif self.phase is Phase.OFFBOARD:
            self._neutral(stamp, euler)
        elif self.phase is Phase.ARM:
            if self._pending is None and self._deferred is None and now >= self._arm_retry_at:
                # the arm goes out alone: this tick's setpoint waits for the ACK, so the first setpoint
                # of the flight is the controller's at scenario time 0 (lockstep vehicles wait for it)
                self._deferred = (stamp, euler)
                self._arm_stamp = stamp
                self._command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            else:
                self._neutral(stamp, euler)

    def prearm_state(self) -> str:
        """What the vehicle says stands in the way of arming: its latest pre-arm STATUSTEXT (ArduPilot's
        "PreArm: ...", PX4's "Preflight Fail: ..."), and SYS_STATUS's pre-arm bit with the sensors it
        reports unhealthy (PX4 says it there and in EVENTs, not in STATUSTEXT). Empty if it says nothing."""
        parts = []
        # ArduPilot: "PreArm: ..." while waiting, "Arm: ..." for a refused arm; PX4: "Preflight Fail: ..."
        texts = [t for t in self.statustext if t.lower().startswith(("prearm", "arm:", "preflight"))
                 or any(k in t.lower() for k in ("pre-arm", "arming denied", "arming refused"))]
        if texts:
            parts.append(repr(texts[-1]))
        st = self._sys_status
        health_only = self.dialect is not None and self.dialect.prearm_health_only  # where the dialect sets the bit
        if st is not None and (st.onboard_control_sensors_present & mavlink2.MAV_SYS_STATUS_PREARM_CHECK or health_only):
            if not st.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK:
                enabled = st.onboard_control_sensors_enabled
                bad = [e.name.removeprefix("MAV_SYS_STATUS_SENSOR_").removeprefix("MAV_SYS_STATUS_").lower()
                       for bit, e in mavlink2.enums["MAV_SYS_STATUS_SENSOR"].items()
                       if bit != mavlink2.MAV_SYS_STATUS_PREARM_CHECK and bit & enabled
                       and not bit & st.onboard_control_sensors_health and bit & (bit - 1) == 0]
                parts.append("SYS_STATUS: pre-arm checks failing" + (f" (unhealthy: {', '.join(bad)})" if bad else ""))
        return "; ".join(parts)

    def velocity_bandwidth(self) -> float | None:
        """[rad/s] of the consistent-velocity filter flown with, or None (the estimator's velocity as sent)."""
        bw = self.cfg.velocity_bandwidth
        if bw is None:
            bw = self.dialect.velocity_bandwidth if self.dialect is not None else None
        return bw if bw else None

    def stamped_samples(self) -> bool:
        """Whether the learners take the telemetry's stamps as its sample instants (the dialect's say)."""
        return bool(self.dialect.stamped_samples) if self.dialect is not None else False

    def _start_flight(self) -> None:
        stamp, _ = self._deferred if self._deferred is not None else (self._last_tick_ms, None)
        self._deferred = None
        bw = self.velocity_bandwidth()
        # (again after a resume: the filter starts from the position it is given, nothing from before the gap)
        self._velocity = ConsistentVelocity(omega=bw) if bw is not None else None
        if self._t0_ms is not None:  # resuming after a failsafe: the scenario clock keeps running
            self._arm_unanswered = None
            self.phase = Phase.FLY
            self.say("offboard control resumed")
            self._fly_tick(stamp, self._att, self._pos, time.monotonic())
            return
        if self._arm_unanswered is not None:
            self.say("an earlier arm command got no answer and no heartbeat since says disarmed: scenario clock "
                     f"started at it, {(stamp - self._arm_unanswered[0]) / 1000.0:.2f} s ago")
        self._t0_ms = self._armed_at(stamp)
        self.flight_start = time.monotonic()
        self.phase = Phase.FLY
        self.say("armed in offboard: scenario clock started, the controller flies")
        if bw is not None:
            self.say(f"flying on the vehicle's velocity made consistent with its position below {bw:g} rad/s "
                     "(--velocity-bandwidth 0: as sent)")
        self._fly_tick(stamp, self._att, self._pos, time.monotonic())

    def _fly_tick(self, stamp: int, att, pos, now: float) -> None:  # noqa: ANN001
        t = (stamp - self._t0_ms) / 1000.0
        if t > self.cfg.duration + 1e-9:
            self.exit_reason = "duration reached"
            self.phase = Phase.DONE
            return
        tel = telemetry_from_ned(t, [pos.x, pos.y, pos.z], [pos.vx, pos.vy, pos.vz], [att.roll, att.pitch, att.yaw],
                                 [att.rollspeed, att.pitchspeed, att.yawspeed])
        if self._velocity is not None:
            tel = replace(tel, velocity=self._velocity.update(t, tel.position, tel.velocity))
            self._bias_sq += self._velocity.bias ** 2
        # the commands go out before the learners work (a controller with command() and learn()); the learners'
        # slice of policy iteration then overlaps with the vehicle's step instead of delaying it
        out = self.ctrl.command(tel) if self._split else self.ctrl.tick(tel)
        if not (math.isfinite(out.thrust) and all(map(math.isfinite, out.attitude_ref))
                and all(map(math.isfinite, out.torque))):
            # never reaches the actuators: a level, hover-thrust command goes instead (counted, said once a second)
            self.unsafe_outputs += 1
            if self.unsafe_outputs == 1 or self.ticks % 100 == 0:
                self.say(f"controller output not finite at t = {t:.2f} s: neutral command sent instead")
            self._neutral(stamp, np.array([0.0, 0.0, tel.euler[2]]))
            self._learn(t, out)
            self.ticks += 1
            return
        torque = out.torque if self.torque_path else None
        self._setpoints(stamp, self._thrust_norm(out.thrust), out.attitude_ref, torque)
        self.record.latency_s.append(time.monotonic() - now)
        self.link.flush_taps()  # this tick's frames to the log, now that its setpoints are out (log time order kept)
        out = self._learn(t, out)
        c = getattr(self.ctrl, "games", None)
        if c is not None:
            for i, (game, xi, u) in enumerate(zip(c, (out.xi1, out.xi2), (out.u1, out.u2))):
                self._jsum[i] += stage_cost(xi, u, game.costs.Q, game.costs.R)
        z = self.cfg.zenoh
        if z is not None:
            self._publish(z, t, out)
        if self.cfg.log is not None and self.ticks % 100 == 0 and hasattr(self.cfg.log, "cost"):
            k = max(self.ticks, 1)
            self.cfg.log.cost({"t": t, "J1": self._jsum[0] / k, "J2": self._jsum[1] / k})
            self.cfg.log.status({"t": t, "phase": self.phase.name.lower(), "hold": self.hold_result,
                                 "learners": [lr.describe() for lr in getattr(self.ctrl, "learners", ())],
                                 "sample_times": "stamped" if self.stamped_samples() else "nominal"})
        log = self.cfg.log
        if log is not None:
            log.tick(out, stamp, tel.position, frames.euler_to_quaternion(tel.euler), tel.euler)
            names = ("position", "attitude")
            for i, why, terms in getattr(self.ctrl, "learner_restarts", ()):  # before the input they precede
                log.learner_restart(names[i], t, why, terms)
            for i, args, worked in getattr(self.ctrl, "learner_inputs", ()):
                log.learner_input(names[i], args, worked)
            for i, lr in enumerate(getattr(self.ctrl, "learners", ())):
                # every iteration once, those of an attempt whose data a restart dropped included
                done = getattr(lr, "discarded_history", [])
                while self._logged_iterations[i] < len(done) + len(lr.history):
                    k = self._logged_iterations[i]
                    log.iteration(lr.name, done[k] if k < len(done) else lr.history[k - len(done)], self.ctrl.bases)
                    self._logged_iterations[i] += 1
        r = self.record
        r.t.append(t)
        r.xi1.append(out.xi1)
        r.xi2.append(out.xi2)
        r.u1.append(out.u1)
        r.u2.append(out.u2)
        r.learned.append(out.learned)
        self.ticks += 1
        if self._prepare is not None:  # the next period's telemetry-free part, for the stamp one step on
            if self._last_stamp is not None and stamp > self._last_stamp:
                self._prepare((2 * stamp - self._last_stamp - self._t0_ms) / 1000.0)
            self._last_stamp = stamp

    def _learn(self, t: float, out):  # noqa: ANN001, ANN202 - ControlOutput
        """The period's second half (a split controller's learn()), then what its learners did, said;
        returns the period's output as it stands after it."""
        if self._split:
            out = self.ctrl.learn()
        for text in getattr(self.ctrl, "events", ()):
            self._learner_event(t, text)
        return out

    def _learner_event(self, t: float, text: str) -> None:
        """A learner switched, gave up or reverted: said, logged and published at once."""
        self.learner_events.append((t, text))
        self.say(f"t = {t:.2f} s: {text}")
        learners = [lr.describe() for lr in getattr(self.ctrl, "learners", ())]
        if self.cfg.log is not None and hasattr(self.cfg.log, "status"):
            self.cfg.log.status({"t": t, "phase": self.phase.name.lower(), "hold": self.hold_result,
                                 "learners": learners, "event": text})
        if self.cfg.zenoh is not None:
            self.cfg.zenoh.status(t, self.phase.name.lower(), learners, self.hold_result, event=text)

    def _publish(self, z, t: float, out) -> None:  # noqa: ANN001
        """Zenoh: tracking at 10 Hz, costs, status and weights at 1 Hz and at every new iteration."""
        n = self.ticks
        if n % 10 == 0:
            z.tracking(t, out.xi1, out.xi2)
        learners = getattr(self.ctrl, "learners", ())
        new_iteration = False
        for i, lr in enumerate(learners):
            if len(lr.history) != self._published_iterations[i]:
                self._published_iterations[i] = len(lr.history)
                z.weights(t, lr, self.ctrl.bases)
                new_iteration = True
        if n % 100 == 0:
            k = max(n, 1)
            z.cost(t, self._jsum[0] / k, self._jsum[1] / k)
            z.status(t, self.phase.name.lower(), [lr.describe() for lr in learners], self.hold_result)
            if not new_iteration:
                for lr in learners:
                    z.weights(t, lr, self.ctrl.bases)

    # ------------------------------------------------------------------ exit
    def _leave_safe(self) -> None:
        if self.link.vehicle is None or self.dialect is None:
            return
        if self.phase in (Phase.CONNECT, Phase.PARAMS, Phase.STREAM):
            return  # offboard was never asked for: nothing to undo
        if self._vehicle_lost:
            self.hold_result = "vehicle lost: not asked"
            return
        hold = self.dialect.hold_custom()
        for _ in range(3):  # ask, and wait for the answer: a pilot must know what state it is left in
            try:
                self.link.send(mavlink2.MAVLink_command_long_message(
                    *self._target(), mavlink2.MAV_CMD_DO_SET_MODE, 0, *hold, 0, 0, 0, 0))
                end = time.monotonic() + 0.5
                while time.monotonic() < end:
                    for msg in self.link.recv(0.05):
                        if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_ACK and msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
                            ok = msg.result == mavlink2.MAV_RESULT_ACCEPTED
                            self.hold_result = "accepted" if ok else f"refused ({msg.result})"
                            self.say("the vehicle holds position (HOLD accepted)" if ok else
                                     f"the vehicle REFUSED to hold (result {msg.result}): take over")
                            return
            except (OSError, LinkError):
                break
        self.hold_result = "no answer"
        self.say("asked the vehicle to hold position, but it did not answer: check it")

    def summary(self) -> dict:
        from controller.report import game_report

        r = self.record
        wall = time.monotonic() - self.wall_start
        out: dict = {"ticks": self.ticks, "telemetry_dropped": self.telemetry_dropped,
                     "telemetry_timeouts": self.telemetry_timeouts, "wall_s": wall,
                     "scenario_s": r.t[-1] if r.t else 0.0,
                     "realtime_factor": (r.t[-1] / wall) if r.t and wall > 0 else 0.0,
                     # [s] wall from the armed tick to now: the flight alone, without finding the vehicle
                     "flight_wall_s": time.monotonic() - self.flight_start if self.flight_start else 0.0,
                     "dialect": self.dialect.name if self.dialect else None, "torque_path": self.torque_path,
                     "link": self.link.stats.as_dict(), "exit_reason": self.exit_reason, "hold": self.hold_result,
                     "resumed": self.resumed, "unsafe_outputs": self.unsafe_outputs,
                     "refusals_contradicted": self.refusals_contradicted, "arm_refusals": self.arm_refusals,
                     "streams": {st.name: {"asked_hz": st.asked_hz, "set_message_interval": st.ack,
                                           "set_message_interval_sent": st.sent,
                                           "request_data_stream": st.fallback,
                                           "measured_hz": self._meters[mid].rate_hz}
                                 for mid, st in self.streams.items()},
                     "log_streams": {st.name: {"asked_hz": st.asked_hz, "set_message_interval": st.ack,
                                               "received": self.log_stream_counts[mid]}
                                     for mid, st in self.log_streams.items()},
                     "learner_events": [{"t": t, "event": e} for t, e in self.learner_events]}
        out["sample_times"] = "stamped" if self.stamped_samples() else "nominal"
        out["failsafe_params"] = [{"name": c.name, "old": c.old, "new": c.new, "why": c.why, "restored": r}
                                  for c, r in self.failsafe_set]
        bw = self.velocity_bandwidth()
        out["velocity"] = {"source": "estimator" if bw is None else "consistent with position", "bandwidth_rad_s": bw,
                           "correction_rms_m_s": (np.sqrt(self._bias_sq / self.ticks).tolist()
                                                  if bw is not None and self.ticks else None)}
        if r.t:
            dt = float(np.median(np.diff(r.t))) if len(r.t) > 1 else 0.01
            t = np.array(r.t)
            m = flight_metrics(t, np.array(r.xi1), np.array(r.u1), np.array(r.xi2), np.array(r.u2),
                               np.array(r.xi2)[:, 2], dt)
            out.update(m.as_dict())
            lat = np.array(r.latency_s) * 1e3
            out["tick_latency_ms"] = {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99))}
            learned = np.array(r.learned)
            out["switched_at_s"] = [float(t[np.argmax(learned[:, i])]) if learned[:, i].any() else None for i in range(2)]
        for i, name in enumerate(("position", "attitude")):
            if getattr(self.ctrl, "learners", ()):
                out[name] = game_report(self.ctrl, i)
        return out


