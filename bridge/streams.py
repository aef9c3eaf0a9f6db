"""Telemetry streams: asking an autopilot for the messages the companion needs, at the rate it wants,
and measuring what actually arrives.

A real autopilot does not send what a companion needs unasked: ArduPilot sends only HEARTBEAT on its
SITL port until streams are requested; PX4 sends ATTITUDE at 100 Hz and LOCAL_POSITION_NED at 30 Hz
by default. The standard request is MAV_CMD_SET_MESSAGE_INTERVAL per message (acknowledged with a
COMMAND_ACK); REQUEST_DATA_STREAM (per stream group, never acknowledged) is the fallback for
autopilots that refuse it. Rates are measured on the vehicle's own clock (``time_boot_ms``), so a
lockstep vehicle's 100 Hz is 100 Hz however fast the wall clock runs. Pure framing and counting: the
companion sends and receives.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

#: The messages the control loop reads, and the REQUEST_DATA_STREAM group that carries each
#: (ArduPilot: ATTITUDE in EXTRA1, LOCAL_POSITION_NED in POSITION).
NEEDED: dict[int, tuple[str, int]] = {
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: ("ATTITUDE", mavlink2.MAV_DATA_STREAM_EXTRA1),
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", mavlink2.MAV_DATA_STREAM_POSITION),
}

RESULTS = {mavlink2.MAV_RESULT_ACCEPTED: "accepted", mavlink2.MAV_RESULT_TEMPORARILY_REJECTED: "temporarily rejected",
           mavlink2.MAV_RESULT_DENIED: "denied", mavlink2.MAV_RESULT_UNSUPPORTED: "unsupported",
           mavlink2.MAV_RESULT_FAILED: "failed", mavlink2.MAV_RESULT_IN_PROGRESS: "in progress"}


def log_stream_id(name: str) -> int:
    """The MAVLink 2 (common) message id of ``name`` (e.g. ``HIL_STATE_QUATERNION``), for a stream asked for
    the log alone; a name that is no message, or one the control loop asks for itself, is an error that says so."""
    mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if not isinstance(mid, int):
        raise ValueError(f"{name!r} is not a MAVLink message of the common dialect (e.g. HIL_STATE_QUATERNION, "
                         "HIGHRES_IMU, ODOMETRY)")
    if mid in NEEDED:
        raise ValueError(f"{name.upper()} is asked for already (the control loop reads it, at --telemetry-rate)")
    return mid


def interval_command(target: tuple[int, int], msg_id: int, rate_hz: float,
                     confirmation: int = 0) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_SET_MESSAGE_INTERVAL: ``msg_id`` every 1/rate_hz s (param2 in µs); ``confirmation``: 0 for
    the first transmission, 1, 2, ... for the repeats of an unanswered one (MAVLink's command protocol)."""
    if not rate_hz > 0:
        raise ValueError(f"a stream rate must be > 0 Hz, got {rate_hz!r}")
    return mavlink2.MAVLink_command_long_message(target[0], target[1], mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                 confirmation, float(msg_id), 1e6 / rate_hz, 0, 0, 0, 0, 0)


def data_stream_requests(target: tuple[int, int], rate_hz: float) -> list[mavlink2.MAVLink_request_data_stream_message]:
    """REQUEST_DATA_STREAM for each group that carries a needed message (the rate rounded to whole Hz)."""
    groups = sorted({g for _, g in NEEDED.values()})
    return [mavlink2.MAVLink_request_data_stream_message(target[0], target[1], g, max(1, round(rate_hz)), 1)
            for g in groups]


@dataclass
class StreamState:
    """What was asked for one message and what came back (for the summary, the log and the terminal)."""

    name: str
    asked_hz: float
    ack: str | None = None  # the COMMAND_ACK's result to SET_MESSAGE_INTERVAL, None: none came
    sent: int = 0  # SET_MESSAGE_INTERVAL transmissions (repeated while unanswered)
    fallback: bool = False  # REQUEST_DATA_STREAM was sent for its group
    measured_hz: float | None = None  # on the vehicle's clock, over the last samples

    def request_text(self) -> str:
        """What came of SET_MESSAGE_INTERVAL, e.g. 'SET_MESSAGE_INTERVAL accepted (sent 2 times)'."""
        return f"SET_MESSAGE_INTERVAL {self.ack or 'not answered'}" + (f" (sent {self.sent} times)" if self.sent > 1 else "")

    def describe(self) -> str:
        how = self.request_text() + (", REQUEST_DATA_STREAM sent" if self.fallback else "")
        got = "nothing yet" if self.measured_hz is None else f"{self.measured_hz:.0f} Hz arriving"
        return f"{self.name}: asked {self.asked_hz:g} Hz ({how}); {got}"


@dataclass
class RateMeter:
    """Arrival rate of one message on the vehicle's clock: distinct ``time_boot_ms`` stamps over the last
    ``span`` samples (duplicates and stamps going back are not arrivals)."""

    span: int = 200
    _stamps: deque = field(default_factory=deque, init=False)

    def add(self, time_boot_ms: int) -> None:
        if self._stamps and time_boot_ms <= self._stamps[-1]:
            return
        self._stamps.append(int(time_boot_ms))
        while len(self._stamps) > self.span:
            self._stamps.popleft()

    @property
    def rate_hz(self) -> float | None:
        if len(self._stamps) < 3 or self._stamps[-1] == self._stamps[0]:
            return None
        return 1000.0 * (len(self._stamps) - 1) / (self._stamps[-1] - self._stamps[0])
