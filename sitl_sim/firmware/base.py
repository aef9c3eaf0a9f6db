"""What an autopilot personality decides, behind one interface; the server (sockets, lockstep, the
plant, the sensors) asks it and sends what it says.

A personality holds the firmware's rules on the vehicle's clock: its modes, arming and readiness,
what a setpoint means, its failsafes, which telemetry it streams at which rate, its parameters and
how it says all that on the wire (HEARTBEAT, SYS_STATUS, STATUSTEXT). Setpoints arrive decoded to
ENU/FLU (frames are converted at the MAVLink boundary, :mod:`sitl_sim.mavlink_vehicle`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

from pymavlink.dialects.v20 import common as mavlink2

from sitl_sim import mavlink_vehicle as mv
from sitl_sim.autopilot import SEV_INFO, OffboardSetpoint, StatusEvent
from sitl_sim.params import ParamTable
from sitl_sim.plant import ActuatorCommand, VehicleState

#: REQUEST_DATA_STREAM groups -> the messages of ours each carries (ArduCopter's grouping: EXT_STAT,
#: POSITION, EXTRA1; the rest of its groups carry nothing we send)
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: (mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
                                               mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    mavlink2.MAV_DATA_STREAM_RAW_SENSORS: (),
    mavlink2.MAV_DATA_STREAM_RC_CHANNELS: (),
    mavlink2.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    mavlink2.MAV_DATA_STREAM_POSITION: (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,),
    mavlink2.MAV_DATA_STREAM_EXTRA1: (mavlink2.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink2.MAV_DATA_STREAM_EXTRA2: (),
    mavlink2.MAV_DATA_STREAM_EXTRA3: (),
}


class Streams:
    """Which telemetry messages go out and how often, on the vehicle's clock (ms since boot).

    ``intervals``: message id -> interval [ms], or None (not sent). An interval below the control
    period means every step (the vehicle samples once per step). ``max_rate``: [Hz] the fastest a
    stream may be asked for (the rest is clamped)."""

    def __init__(self, intervals: dict[int, float | None], period_ms: float, max_rate: float = math.inf) -> None:
        self.defaults = dict(intervals)
        self.intervals = dict(intervals)
        self.period_ms = float(period_ms)
        self.max_rate = max_rate
        self._next: dict[int, float] = {}
        self._update()

    def _update(self) -> None:
        # every_step: every message goes out every step (nothing to decide per message)
        self.every_step = all(v is not None and v <= self.period_ms + 1e-9 for v in self.intervals.values())

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 stops it, 0 restores the default, > 0 sets it; False if unknown."""
        if msg_id not in self.defaults or not math.isfinite(interval_us):
            return False
        if interval_us == 0:
            self.intervals[msg_id] = self.defaults[msg_id]
        elif interval_us < 0:
            self.intervals[msg_id] = None
        else:
            self.intervals[msg_id] = max(interval_us / 1000.0, 1000.0 / self.max_rate)
        self._next.pop(msg_id, None)
        self._update()
        return True

    def set_group(self, group: int, rate_hz: float, start: bool) -> bool:
        """REQUEST_DATA_STREAM: every message of ``group`` (or of all, MAV_DATA_STREAM_ALL) at ``rate_hz``."""
        ids = sum(STREAM_GROUPS.values(), ()) if group == mavlink2.MAV_DATA_STREAM_ALL else STREAM_GROUPS.get(group)
        if ids is None:
            return False
        for mid in ids:
            if mid in self.defaults:
                on = start and rate_hz > 0
                self.set_interval(mid, 1e6 / rate_hz if on else -1)
        return True

    def due(self, msg_id: int, t_ms: int) -> bool:
        """Whether ``msg_id`` goes out with the sample stamped ``t_ms`` (call once per step and message)."""
        interval = self.intervals.get(msg_id)
        if interval is None:
            return False
        if interval <= self.period_ms + 1e-9:
            return True
        nxt = self._next.get(msg_id)
        if nxt is None or t_ms >= nxt - 1e-6:
            # the next one an interval on, but never behind the present (a stream just started)
            self._next[msg_id] = (t_ms if nxt is None or t_ms - nxt > interval else nxt) + interval
            return True
        return False

    def rate_hz(self, msg_id: int) -> float | None:
        interval = self.intervals.get(msg_id)
        return None if interval is None else 1000.0 / max(interval, self.period_ms)


class Firmware(ABC):
    """One autopilot's personality: its modes, arming, failsafes and wire behaviour. The server calls
    these on the vehicle's clock (``t`` [s] since boot); a third autopilot is one new subclass."""

    name: str
    autopilot: int  # MAV_AUTOPILOT of its HEARTBEAT
    params: ParamTable
    streams: Streams
    events: list[StatusEvent]  # sentences for STATUSTEXT, sent and cleared by the server
    armed: bool
    scenario_started_at: float | None  # [s] when first armed in the companion's mode (the scenario's start)
    failsafe_count: int
    #: integer parameters travel as their bytes in PARAM_VALUE/PARAM_SET's float (PX4), not as numbers
    param_bytewise: bool = False

    # ---------------------------------------------------------------- state the server reads
    @property
    @abstractmethod
    def mode_label(self) -> str:
        """The flight mode as the firmware names it (summary, Zenoh status)."""

    @property
    @abstractmethod
    def offboard(self) -> bool:
        """In the mode a companion flies in (PX4 OFFBOARD; ArduCopter GUIDED_NOGPS/GUIDED)."""

    @property
    @abstractmethod
    def landing(self) -> bool:
        """Armed and landing (the server puts a ground plane under a scenario that has none)."""

    @property
    @abstractmethod
    def failsafe_text(self) -> str | None:
        """The failsafe in force, in words (None: none)."""

    @property
    @abstractmethod
    def state_key(self) -> tuple:
        """What a HEARTBEAT reports (armed, mode, failsafe): a change sends one at once."""

    def say(self, text: str, severity: int = SEV_INFO) -> None:
        """Queue a STATUSTEXT sentence (at most 50 characters)."""
        self.events.append(StatusEvent(text[:50], severity))

    @staticmethod
    def custom_mode_asked(base_mode: float, custom: float) -> int | None:
        """DO_SET_MODE's custom mode number, or None without the CUSTOM_MODE flag or with non-finite params."""
        if not mv.finite(base_mode, custom) or not int(base_mode) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return int(custom)

    # ---------------------------------------------------------------- the wire
    @abstractmethod
    def heartbeat(self) -> mavlink2.MAVLink_heartbeat_message: ...

    @abstractmethod
    def status_messages(self, errors_comm: int, load_permille: int, on_ground: bool) -> list[mavlink2.MAVLink_message]:
        """What goes out with every HEARTBEAT besides it (SYS_STATUS, EXTENDED_SYS_STATE: as the firmware does)."""

    @abstractmethod
    def decode_setpoint(self, msg: mavlink2.MAVLink_message) -> OffboardSetpoint | str | None:
        """SET_ATTITUDE_TARGET / SET_ACTUATOR_CONTROL_TARGET by this firmware's rules: a setpoint, the
        reason it is rejected (malformed: counted), or None (well formed but not taken here: ignored)."""

    @abstractmethod
    def mode_from_command(self, base_mode: float, custom: float, custom_sub: float) -> object | None:
        """DO_SET_MODE's params (SET_MODE: custom_mode split the firmware's way) -> a mode, or None."""

    @abstractmethod
    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> object | None: ...

    @abstractmethod
    def request_mode(self, t: float, mode: object | None, state: VehicleState) -> int:
        """A MAV_RESULT (and STATUSTEXT via ``events`` on refusal)."""

    @abstractmethod
    def request_arm(self, t: float, arm: bool, force: bool, state: VehicleState) -> int: ...

    @abstractmethod
    def land(self, t: float, state: VehicleState) -> int:
        """MAV_CMD_NAV_LAND."""

    def set_message_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL (both firmwares take it)."""
        return 0 if self.streams.set_interval(int(msg_id), interval_us) else 2

    def request_data_stream(self, group: int, rate_hz: float, start: bool) -> bool:
        """REQUEST_DATA_STREAM (never acknowledged); False: this firmware ignores it."""
        return False

    @abstractmethod
    def on_setpoint(self, t: float, sp: OffboardSetpoint) -> None: ...

    def on_heartbeat(self, t: float, sysid: int) -> None:
        """A HEARTBEAT from system ``sysid`` at t [s] (a ground-station failsafe watches one); nothing by default."""

    @abstractmethod
    def update(self, t: float, state: VehicleState, dt: float) -> ActuatorCommand:
        """Supervise (readiness, failsafes, landing) and return the command for [t, t + dt]."""

    def take_wire_events(self) -> list[tuple[int, int, bytes]]:
        """EVENTs (id, log_levels, arguments) to send now, taken from the queue: PX4's events protocol
        (:mod:`bridge.events`); none by default."""
        return []

    def ready(self, t: float) -> bool:
        """Whether its estimator is ready (a local position exists, arming may pass)."""
        return True

    def has_local_position(self, t: float) -> bool:
        """Whether LOCAL_POSITION_NED may go out (ArduPilot: not before its estimator has an origin)."""
        return self.ready(t)
