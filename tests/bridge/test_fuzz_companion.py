"""Property-based fuzzing of the companion's MAVLink input path: its handlers and its UDP link.

The handlers (``Companion._handle`` and the tick it drives, ``_maybe_tick``) get decoded frames of
every message type the companion reads (ATTITUDE, LOCAL_POSITION_NED, HEARTBEAT, PARAM_VALUE,
STATUSTEXT, COMMAND_ACK) and some it does not, with float32 specials (NaN, ±Inf, ±FLT_MAX,
subnormals), integers over their wire ranges and time_boot_ms going back, standing still and
jumping, in every phase of a flight (streaming, asking for offboard, arming, flying) and while it
reads parameters. A fake link (no sockets) captures every frame the companion sends. Checked after
every frame: nothing but the documented CompanionError escapes (the vehicle's clock going back by
more than 1 s while flying); non-finite or out-of-range samples and parameters are never stored
and are counted (``telemetry_dropped``); every setpoint sent is finite and in range (thrust 0..1,
a unit quaternion, torque -1..1) with stamps that never go back.

The link: random and mutated datagrams and valid frames from the locked vehicle, from other system
ids and from another address spoofing the vehicle's id go through ``UdpLink.recv`` over loopback;
only the locked vehicle's frames come out and every other valid frame is counted.
"""

from __future__ import annotations

import copy
import math
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m2

from bridge.companion import Companion, CompanionConfig, CompanionError, Phase
from bridge.framing import FrameStats, make_mav, parse_datagram
from bridge.link import ConnStats, UdpLink, Vehicle
from controller.factory import make_controller
from controller.games import NominalModel
from sitl_sim.params import ParamTable
from sitl_sim.vehicle import load_vehicle

VSYS, VCOMP = 1, 1  # the vehicle
OUR_SYS, OUR_COMP = 245, 191  # the companion
F32_MAX = 3.4028234663852886e38
F32_SPECIALS = (math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e30, -1e30, 1e9, -1e9, 1.401298464324817e-45,
                -1.401298464324817e-45, 1.1754942106924411e-38, 0.0, -0.0, 1.0, -1.0, 3.1415927, -3.1415927,
                1.5707964, 6.2831855, 4.0)
V = load_vehicle()
PARAMS = ParamTable.for_vehicle(V, 0.01)
SCALE_PARAMS = ("MPC_THR_HOVER", "UAV_THR_MAX", "UAV_TRQ_MAX_R", "UAV_TRQ_MAX_P", "UAV_TRQ_MAX_Y", "UAV_MASS")
_CTRL = make_controller("r3f2-irl", NominalModel.from_vehicle(V), thrust_max=V.thrust_max,
                        torque_max=tuple(V.torque_max))
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def f32() -> st.SearchStrategy[float]:
    return st.one_of(st.sampled_from(F32_SPECIALS), st.floats(width=32))


def u(bits: int) -> st.SearchStrategy[int]:
    hi = (1 << bits) - 1
    return st.one_of(st.sampled_from((0, 1, hi)), st.integers(0, hi))


# ---------------------------------------------------------------------- wire and the fake link
_VEHICLE_MAVS: dict[int, m2.MAVLink] = {}
_RX = make_mav(OUR_SYS, OUR_COMP)


def wire(msg: m2.MAVLink_message, sysid: int = VSYS, compid: int = VCOMP) -> m2.MAVLink_message:
    """``msg`` as the companion would decode it from the vehicle: packed, parsed, float32 fields."""
    mav = _VEHICLE_MAVS.setdefault(sysid * 256 + compid, m2.MAVLink(None, sysid, compid))
    frame = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    out = parse_datagram(_RX, frame, FrameStats())
    assert len(out) == 1 and bytes(out[0].get_msgbuf()) == frame
    return out[0]


class FakeLink:
    """What Companion needs of a link, without sockets: sends are packed (as a real send would)
    and kept; parameter requests are answered from ``answers`` (a vehicle's PARAM_VALUEs)."""

    def __init__(self, answers: dict[str, float]) -> None:
        self.stats = ConnStats()
        self.mav = make_mav(OUR_SYS, OUR_COMP)
        self.tap = None
        self.vehicle: Vehicle | None = None
        self.sent: list[m2.MAVLink_message] = []
        self.inbox: list[m2.MAVLink_message] = []
        self.answers = answers

    def flush_taps(self) -> None:  # (no tap: nothing kept)
        pass

    def send(self, *msgs: m2.MAVLink_message) -> None:
        for msg in msgs:
            msg.pack(self.mav)  # an unpackable setpoint (int out of range, float beyond float32) raises here
            self.mav.seq = (self.mav.seq + 1) & 0xFF
            if msg.get_msgId() == m2.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
                name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
                if name in self.answers:
                    self.inbox.append(wire(m2.MAVLink_param_value_message(
                        name.encode(), self.answers[name], m2.MAV_PARAM_TYPE_REAL32, len(PARAMS), 0)))
        self.sent.extend(msgs)

    def send_fields(self, items: list[tuple[type, tuple]]) -> None:
        self.send(*[cls(*fields) for cls, fields in items])

    def recv(self, timeout: float) -> list[m2.MAVLink_message]:
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None: ...


def vehicle_heartbeat(armed: bool = False, main_mode: int = 4, sub: int = 3) -> m2.MAVLink_message:
    base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return wire(m2.MAVLink_heartbeat_message(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, base,
                                             (main_mode << 16) | (sub << 24), m2.MAV_STATE_ACTIVE, 3))


class Rig:
    """A companion on a fake link, driven tick by tick as its run loop would (without the loop)."""

    def __init__(self, answers: dict[str, float] | None = None, param_timeout: float = 5.0) -> None:
        self.link = FakeLink(dict(answers) if answers is not None else {n: PARAMS[n] for n in PARAMS.names()})
        self.comp = Companion(self.link, copy.deepcopy(_CTRL), CompanionConfig(
            duration=30.0, mass=V.body.mass, gravity=V.body.gravity, param_timeout=param_timeout,
            ack_grace=0.0))  # refusals stand at once (test_arming checks the grace)
        self.ms = 0
        self.checked = 0  # frames of link.sent already checked
        self.last_stamp = -1
        self.flying = False

    def connect(self) -> None:
        """Lock onto the vehicle and read its parameters (what Companion.run does first)."""
        self.link.vehicle = Vehicle(VSYS, VCOMP, m2.MAV_AUTOPILOT_PX4, m2.MAV_TYPE_QUADROTOR, ("127.0.0.1", 14580))
        self.comp._handle(vehicle_heartbeat())
        self.comp._read_params()
        self.comp.phase = Phase.STREAM

    def handle(self, msg: m2.MAVLink_message) -> None:
        self.comp._handle(msg)
        self.comp._maybe_tick(time.monotonic())
        self.comp._settle_refusal(time.monotonic())
        self.check_sent()

    def clean_tick(self, dt_ms: int = 10) -> None:
        self.ms += dt_ms
        self.comp._handle(wire(m2.MAVLink_attitude_message(self.ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)))
        self.handle(wire(m2.MAVLink_local_position_ned_message(self.ms, 0.0, 0.0, -0.1, 0.0, 0.0, 0.0)))

    def pending(self) -> int | None:
        p = self.comp._pending
        return p[0] if p else None

    def ack(self, command: int, result: int = m2.MAV_RESULT_ACCEPTED) -> None:
        self.handle(wire(m2.MAVLink_command_ack_message(command, result, 0, 0, OUR_SYS, OUR_COMP)))

    def drive_to(self, phase: Phase) -> None:
        """Clean telemetry and accepting ACKs until the companion is in ``phase``."""
        for _ in range(400):
            if self.comp.phase is phase:
                return
            if self.comp.phase is Phase.OFFBOARD and self.pending() == m2.MAV_CMD_DO_SET_MODE:
                self.ack(m2.MAV_CMD_DO_SET_MODE)
            elif self.comp.phase is Phase.ARM and self.pending() == m2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM)
            else:  # telemetry time is what counts: 100-ms steps stream the 1.2 s quickly
                self.clean_tick(100 if self.comp.phase is Phase.STREAM else 10)
        raise AssertionError(f"stuck in {self.comp.phase} on the way to {phase}")

    def check_sent(self) -> None:
        """Every frame sent since the last check: finite, in range, stamps never going back (but for
        the flight's first setpoint: it is stamped with the tick the arm command went out at, scenario
        time 0, even if the ACK came after later ticks)."""
        if self.comp.phase is Phase.FLY and not self.flying:
            self.flying, self.last_stamp = True, -1
        for msg in self.link.sent[self.checked:]:
            check_outgoing(msg)
            mid = msg.get_msgId()
            if mid == m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
                assert msg.time_boot_ms >= self.last_stamp, "a setpoint stamped before the previous one"
                self.last_stamp = msg.time_boot_ms
            elif mid == m2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                assert msg.time_usec // 1000 >= self.last_stamp
        self.checked = len(self.link.sent)


def check_outgoing(msg: m2.MAVLink_message) -> None:
    mid = msg.get_msgId()
    if mid == m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
        q = np.asarray(msg.q, dtype=float)
        assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-6, msg
        assert math.isfinite(msg.thrust) and 0.0 <= msg.thrust <= 1.0, msg
        assert all(math.isfinite(r) for r in (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate))
        assert (msg.target_system, msg.target_component) == (VSYS, VCOMP)
    elif mid == m2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
        c = np.asarray(msg.controls, dtype=float)
        assert np.all(np.isfinite(c)) and np.all(np.abs(c[:3]) <= 1.0) and 0.0 <= c[3] <= 1.0, msg
        assert msg.group_mlx == 0 and (msg.target_system, msg.target_component) == (VSYS, VCOMP)
    elif mid in (m2.MAVLINK_MSG_ID_COMMAND_LONG, m2.MAVLINK_MSG_ID_PARAM_SET):
        values = [getattr(msg, f"param{i}") for i in range(1, 8)] if mid == m2.MAVLINK_MSG_ID_COMMAND_LONG \
            else [msg.param_value]
        assert all(math.isfinite(v) for v in values), msg


# ---------------------------------------------------------------------- the validity rules (oracle)
ATT_FIELDS = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
POS_FIELDS = ("x", "y", "z", "vx", "vy", "vz")
ANGLE_LIMITS = {"roll": math.pi, "pitch": math.pi / 2, "yaw": 2 * math.pi}  # MAVLink: ±pi (yaw: either convention)


def sample_valid(msg: m2.MAVLink_message) -> bool:
    """A telemetry sample the companion may use: every field finite, angles within their range."""
    fields = ATT_FIELDS if msg.get_msgId() == m2.MAVLINK_MSG_ID_ATTITUDE else POS_FIELDS
    if not all(math.isfinite(getattr(msg, f)) for f in fields):
        return False
    return all(abs(getattr(msg, f)) <= lim + 1e-3 for f, lim in ANGLE_LIMITS.items()) \
        if msg.get_msgId() == m2.MAVLINK_MSG_ID_ATTITUDE else True


def param_valid(name: str, value: float) -> bool:
    """A parameter the companion may keep: finite, and the ones it scales with in their range."""
    if not math.isfinite(value):
        return False
    if name in ("MPC_THR_HOVER", "MOT_THST_HOVER"):
        return 0.0 < value <= 1.0
    if name in SCALE_PARAMS:
        return value > 0.0
    return True


def check_companion_state(comp: Companion) -> None:
    for stored in (comp._att, comp._pos):
        if stored is not None:
            assert sample_valid(stored), stored
    for name, value in comp.params.items():
        assert param_valid(name, value), (name, value)


# ---------------------------------------------------------------------- message strategies
STAMP_STEP = st.one_of(st.just(10), st.just(10), st.just(10), st.sampled_from(
    (0, 20, 50, 60, -10, -999, -1001, -5000, 5000, 60_000)), st.integers(-3000, 3000))
F32, U8, U16, U32 = f32(), u(8), u(16), u(32)
PLAUSIBLE = st.floats(-0.5, 0.5, width=32)
SAMPLE_MODE = st.sampled_from(("plausible", "plausible", "poisoned", "poisoned", "anything"))
POISON_AT = st.lists(st.integers(0, 5), min_size=1, max_size=3)
ODD_STAMP = st.sampled_from((0, (1 << 32) - 1, 1 << 31))


@st.composite
def samples(draw: st.DrawFn, kind: str, base_ms: int) -> m2.MAVLink_message:
    """An ATTITUDE or LOCAL_POSITION_NED sample: plausible, with poisoned fields, or anything."""
    values = [draw(PLAUSIBLE) for _ in range(6)]
    mode = draw(SAMPLE_MODE)
    if mode == "poisoned":
        for i in draw(POISON_AT):
            values[i] = draw(F32)
    elif mode == "anything":
        values = [draw(F32) for _ in range(6)]
    if draw(st.integers(0, 9)) == 0:
        stamp = draw(ODD_STAMP)
    else:
        stamp = min(max(base_ms + draw(STAMP_STEP), 0), (1 << 32) - 1)
    cls = m2.MAVLink_attitude_message if kind == "att" else m2.MAVLink_local_position_ned_message
    return cls(stamp, *values)


COMPID = st.one_of(st.just(VCOMP), st.just(VCOMP), st.just(VCOMP), st.just(VCOMP), U8)
KINDS = st.sampled_from(("att", "pos", "pair", "pair", "pair", "hb", "param", "text", "ack", "other", "timeout"))
HEARTBEAT_FIELDS = st.one_of(
    st.builds(lambda a, m, s: (m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 1 | (128 if a else 0),
                               (m << 16) | (s << 24), 4, 3),
              st.booleans(), st.sampled_from((4, 6, 1, 2, 3)), st.sampled_from((0, 3, 6))),
    st.tuples(U8, U8, U8, U32, U8, U8))
PARAM_NAME = st.one_of(st.sampled_from([*PARAMS.names(), "MOT_THST_HOVER", "GUID_OPTIONS"]),
                       st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ_", min_size=1, max_size=16))
PARAM_VALUE = st.one_of(F32, st.floats(0.125, 50, width=32))
ACK_COMMAND = st.one_of(st.sampled_from((m2.MAV_CMD_DO_SET_MODE, m2.MAV_CMD_COMPONENT_ARM_DISARM)), U16)
ACK_RESULT = st.one_of(st.sampled_from((0, 0, 1, 2, 3, 4)), U8)
ACK_TARGET = st.one_of(st.sampled_from((OUR_SYS, OUR_SYS, 0)), U8)
INT32 = st.integers(-2**31, 2**31 - 1)
OTHER = st.sampled_from((  # messages the companion does not read (a vehicle sends them all the same)
    m2.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0),
    m2.MAVLink_highres_imu_message(0, math.nan, math.inf, -math.inf, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    m2.MAVLink_attitude_quaternion_message(0, math.nan, 0, 0, 0, 0, 0, 0, [0] * 4),
    m2.MAVLink_extended_sys_state_message(0, 1),
    m2.MAVLink_set_attitude_target_message(0, 1, 1, 0, [math.nan] * 4, 0, 0, 0, math.nan),
))


@st.composite
def events(draw: st.DrawFn, base_ms: int) -> tuple[str, object]:
    """One thing the vehicle (or a component of it) sends, or an ACK time-out."""
    kind = draw(KINDS)
    compid = draw(COMPID)
    if kind in ("att", "pos"):
        return kind, (draw(samples(kind, base_ms)), compid)
    if kind == "pair":
        return kind, (draw(samples("att", base_ms)), draw(samples("pos", base_ms)), compid)
    if kind == "hb":
        return kind, (m2.MAVLink_heartbeat_message(*draw(HEARTBEAT_FIELDS)), compid)
    if kind == "param":
        return kind, (m2.MAVLink_param_value_message(draw(PARAM_NAME).encode(), draw(PARAM_VALUE), draw(U8),
                                                     draw(U16), draw(U16)), compid)
    if kind == "text":
        return kind, (m2.MAVLink_statustext_message(draw(U8), draw(st.binary(max_size=50))), compid)
    if kind == "ack":
        return kind, (m2.MAVLink_command_ack_message(draw(ACK_COMMAND), draw(ACK_RESULT), draw(U8), draw(INT32),
                                                     draw(ACK_TARGET), draw(U8)), compid)
    if kind == "other":
        return kind, (draw(OTHER), compid)
    return kind, None


# ---------------------------------------------------------------------- the handler properties
def feed(rig: Rig, kind: str, arg: object) -> None:
    """One event through the handlers, checked against the rules; CompanionError only as documented."""
    comp = rig.comp
    if kind == "timeout":  # what run() does when an ACK does not come within 1 s
        if comp._pending:
            comp._on_ack(comp._pending[0], m2.MAV_RESULT_FAILED)
        rig.check_sent()
        return
    msgs = [arg[0], arg[1]] if kind == "pair" else [arg[0]]
    compid = arg[-1]
    for raw in msgs:
        msg = wire(raw, VSYS, compid)
        mid = msg.get_msgId()
        ours = compid == VCOMP
        dropped0 = comp.telemetry_dropped
        stored0 = comp._att if mid == m2.MAVLINK_MSG_ID_ATTITUDE else comp._pos
        params0 = dict(comp.params)
        texts0 = len(comp.statustext)
        back_ms = stored0.time_boot_ms - msg.time_boot_ms if stored0 is not None and hasattr(msg, "time_boot_ms") \
            else 0
        flying = comp.phase is Phase.FLY
        try:
            comp._handle(msg)
        except CompanionError as exc:
            assert "clock went back" in str(exc)
            assert ours and mid in (m2.MAVLINK_MSG_ID_ATTITUDE, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
            assert flying and back_ms > 1000 and sample_valid(msg)
            event("CompanionError: clock went back")
            raise
        dropped = comp.telemetry_dropped - dropped0
        if mid in (m2.MAVLINK_MSG_ID_ATTITUDE, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            stored = comp._att if mid == m2.MAVLINK_MSG_ID_ATTITUDE else comp._pos
            if not ours:
                assert dropped == 0 and stored is stored0
                outcome = "other component"
            elif not sample_valid(msg):
                assert dropped == 1 and stored is stored0, "an invalid sample was stored"
                outcome = "invalid: dropped"
            elif back_ms > 0:
                assert dropped == 1 and stored is stored0 and not (flying and back_ms > 1000)
                outcome = "older: dropped"
            else:
                assert dropped == 0 and stored is msg
                outcome = "used"
            event(f"{msg.get_type()}: {outcome}")
        elif mid == m2.MAVLINK_MSG_ID_PARAM_VALUE:
            if not ours:
                assert comp.params == params0
            elif param_valid(msg.param_id, msg.param_value):
                assert comp.params[msg.param_id] == msg.param_value and dropped == 0
            else:
                assert comp.params == params0 and dropped == 1, "an invalid parameter was stored"
                event("PARAM_VALUE: invalid, dropped")
        elif mid == m2.MAVLINK_MSG_ID_STATUSTEXT:
            assert len(comp.statustext) == texts0 + int(ours)
        else:
            assert dropped == 0
        check_companion_state(comp)
        comp._maybe_tick(time.monotonic())
        rig.check_sent()


PHASES = st.sampled_from((Phase.STREAM, Phase.OFFBOARD, Phase.ARM, Phase.FLY, Phase.FLY, Phase.FLY))


@FAST
@given(phase=PHASES, data=st.data())
def test_any_vehicle_frame_in_any_phase_is_used_only_if_valid_and_setpoints_stay_valid(phase, data) -> None:
    """Sequences of frames (telemetry with specials and clock jumps, heartbeats, parameters, texts,
    ACKs, other messages, ACK time-outs) in each phase of a flight."""
    rig = Rig()
    rig.connect()
    rig.drive_to(phase)
    event(f"start in {phase.name}")
    n = data.draw(st.integers(1, 30))
    try:
        for _ in range(n):
            base = max(rig.comp._att.time_boot_ms if rig.comp._att else 0,
                       rig.comp._pos.time_boot_ms if rig.comp._pos else 0)
            kind, arg = data.draw(events(base))
            feed(rig, kind, arg)
            if rig.comp.phase is Phase.DONE:
                break
    except CompanionError:
        return  # documented, and checked in feed()
    check_companion_state(rig.comp)
    event(f"end in {rig.comp.phase.name}")


@settings(max_examples=150, deadline=None)
@given(att=st.tuples(*[f32()] * 6), pos=st.tuples(*[f32()] * 6), steps=st.lists(STAMP_STEP, min_size=1, max_size=6))
def test_flying_on_telemetry_with_specials_keeps_every_setpoint_finite_and_in_range(att, pos, steps) -> None:
    """While flying, pairs of samples with any float32 values (huge but finite ones included) and
    clock steps: every setpoint the controller then sends is finite and in range."""
    rig = Rig()
    rig.connect()
    rig.drive_to(Phase.FLY)
    try:
        for step in steps:
            rig.ms = min(max(rig.ms + step, 0), (1 << 32) - 1)
            feed(rig, "pair", (m2.MAVLink_attitude_message(rig.ms, *att), m2.MAVLink_local_position_ned_message(
                rig.ms, *pos), VCOMP))
    except CompanionError:
        return


@settings(max_examples=100, deadline=None)
@given(answers=st.dictionaries(st.sampled_from(SCALE_PARAMS), st.one_of(f32(), st.floats(0.125, 60, width=32)),
                               max_size=6))
def test_parameters_of_any_value_never_make_an_invalid_setpoint(answers) -> None:
    """The vehicle answers its scale parameters with anything: the companion refuses to fly with a
    documented CompanionError, or keeps only valid values and every setpoint it sends is valid."""
    full = {n: PARAMS[n] for n in PARAMS.names()}
    full.update(answers)
    rig = Rig(full, param_timeout=0.01)
    try:
        rig.connect()
    except CompanionError as exc:
        event("refused to fly")
        assert "did not answer" in str(exc) or "torque scale" in str(exc)
        check_companion_state(rig.comp)
        return
    c = rig.comp.cfg
    assert c.hover_thrust is None or 0.0 < c.hover_thrust <= 1.0
    assert c.thrust_max is None or (math.isfinite(c.thrust_max) and c.thrust_max > 0)
    assert c.torque_max is None or all(math.isfinite(v) and v > 0 for v in c.torque_max)
    check_companion_state(rig.comp)
    rig.drive_to(Phase.FLY)
    for _ in range(20):
        rig.clean_tick()
    event("flew")


def test_the_clock_going_back_more_than_a_second_in_flight_is_the_documented_error() -> None:
    rig = Rig()
    rig.connect()
    rig.drive_to(Phase.FLY)
    for _ in range(200):
        rig.clean_tick()
    dropped = rig.comp.telemetry_dropped
    rig.comp._handle(wire(m2.MAVLink_attitude_message(rig.ms - 500, 0, 0, 0, 0, 0, 0)))  # 0.5 s back: dropped
    assert rig.comp.telemetry_dropped == dropped + 1
    with pytest.raises(CompanionError, match="clock went back"):
        rig.comp._handle(wire(m2.MAVLink_attitude_message(rig.ms - 1500, 0, 0, 0, 0, 0, 0)))


# ---------------------------------------------------------------------- the UDP link
@contextmanager
def udp_rig(remote: bool = False) -> Iterator[tuple[UdpLink, socket.socket, socket.socket]]:
    """A UdpLink on 127.0.0.1:0 (udpin, or udpout to the vehicle socket), a vehicle socket and an intruder's."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    link = UdpLink(("127.0.0.1", 0), socks[0].getsockname() if remote else None, OUR_SYS, OUR_COMP)
    try:
        yield link, socks[0], socks[1]
    finally:
        link.close()
        for s in socks:
            s.close()


def deliver(link: UdpLink, sends: list[tuple[socket.socket, bytes]]) -> list[m2.MAVLink_message]:
    """Send the datagrams to the link and receive until every one has been read."""
    want = link.stats.datagrams + len(sends)
    dest = link.sock.getsockname()
    for sock, data in sends:
        sock.sendto(data, dest)
    out: list[m2.MAVLink_message] = []
    end = time.monotonic() + 5.0
    while link.stats.datagrams < want and time.monotonic() < end:
        out.extend(link.recv(0.01))
    assert link.stats.datagrams == want, "loopback lost a datagram"
    return out


def _flip(frame: bytes, i: int, bit: int) -> bytes:
    b = bytearray(frame)
    b[i % len(b)] ^= 1 << bit
    return bytes(b)


_STOCK = m2.MAVLink(None, OUR_SYS, OUR_COMP)  # stock pymavlink's decoder, not bridge.framing


def _decodes_at(data: bytes, i: int) -> bool:
    """Whether stock pymavlink decodes a frame of a known message starting at byte i (length from
    the MAVLink header: v2 12 + len (+13 signed), v1 8 + len)."""
    if data[i] == 0xFD and i + 3 <= len(data):
        total = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
    elif data[i] == 0xFE and i + 2 <= len(data):
        total = 8 + data[i + 1]
    else:
        return False
    if i + total > len(data):
        return False
    try:
        msg = _STOCK.decode(bytearray(data[i : i + total]))
    except Exception:  # noqa: BLE001 - not a frame
        return False
    return not isinstance(msg, m2.MAVLink_unknown)


@st.composite
def garbage(draw: st.DrawFn) -> bytes:
    """Bytes between frames: random, or starting like a frame (a magic byte, a length)."""
    head = draw(st.sampled_from((b"", b"\xfd", b"\xfe")))
    return head + draw(st.binary(max_size=40))


@st.composite
def datagrams(draw: st.DrawFn) -> tuple[str, int, bytes, list[bytes]]:
    """(who sends, the sysid in its frames, datagram, the frames it carries intact, in order): the
    vehicle, or an intruder (another sysid or spoofing the vehicle's); random bytes, valid frames
    (with NaN fields too), mutated frames, garbage between frames. The intact frames are known by
    construction; a datagram in which any other byte starts a frame that stock pymavlink decodes (a
    CRC collision in random or mutated bytes, odds ~1e-5) is not used."""
    who = draw(st.sampled_from(("vehicle", "intruder")))
    sysid = draw(st.one_of(st.just(VSYS), u(8)))
    mav = m2.MAVLink(None, sysid, draw(st.sampled_from((VCOMP, 0, 200))))
    msgs = [
        m2.MAVLink_attitude_message(draw(u(32)), math.nan, 0, 0, 0, 0, 0),
        m2.MAVLink_local_position_ned_message(draw(u(32)), *[draw(f32()) for _ in range(6)]),
        m2.MAVLink_heartbeat_message(2, 12, draw(u(8)), draw(u(32)), 4, 3),
        m2.MAVLink_command_ack_message(draw(u(16)), draw(u(8)), 0, 0, OUR_SYS, OUR_COMP),
        m2.MAVLink_param_value_message(b"MPC_THR_HOVER", draw(f32()), 9, 12, 0),
    ]
    frames = [draw(st.sampled_from(msgs)).pack(mav) for _ in range(draw(st.integers(1, 3)))]
    kind = draw(st.sampled_from(("valid", "valid", "random", "mutated", "one mutated", "truncated",
                                 "garbage+valid")))
    parts: list[tuple[bytes, bool]] = []  # (bytes, an intact frame?) in datagram order
    if kind == "random":
        parts = [(draw(st.binary(min_size=1, max_size=300)), False)]
    elif kind == "mutated":  # one bit of every frame flipped: CRC-16 sees every single-bit error
        parts = [(_flip(f, draw(st.integers(0, 500)), draw(st.integers(0, 7))), False) for f in frames]
    elif kind == "one mutated":  # ... of one frame: the frames around it must still come out
        k = draw(st.integers(0, len(frames) - 1))
        parts = [(_flip(f, draw(st.integers(0, 500)), draw(st.integers(0, 7))), False) if i == k else (f, True)
                 for i, f in enumerate(frames)]
    elif kind == "truncated":  # the frames wholly before the cut are intact
        cut = draw(st.integers(1, sum(map(len, frames)) - 1))
        at = 0
        for f in frames:
            if at + len(f) <= cut:
                parts.append((f, True))
            elif at < cut:
                parts.append((f[: cut - at], False))
            at += len(f)
    elif kind == "garbage+valid":
        parts = [(draw(garbage()), False)]
        for f in frames:
            parts += [(f, True), (draw(garbage()), False)]
    else:
        parts = [(f, True) for f in frames]
    data = b"".join(p for p, _ in parts)
    starts = {sum(len(q) for q, _ in parts[:k]) for k, (_, ok) in enumerate(parts) if ok}
    assume(not any(_decodes_at(data, i) for i in range(len(data)) if i not in starts))
    return who, sysid, data, [p for p, ok in parts if ok]


@settings(max_examples=60, deadline=None)
@given(sends=st.lists(datagrams(), min_size=1, max_size=12))
def test_the_link_returns_only_the_locked_vehicle_and_counts_everything_else(sends) -> None:
    """Locked onto the vehicle: only its (valid) frames come out; a valid frame from another sysid
    or from another address (even spoofing the vehicle's id) is counted as foreign; every datagram,
    byte and bad frame is counted."""
    with udp_rig() as (link, vsock, intruder):
        hb = m2.MAVLink_heartbeat_message(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
        assert deliver(link, [(vsock, hb.pack(m2.MAVLink(None, VSYS, VCOMP)))])
        assert link.vehicle is not None and link.vehicle.address == vsock.getsockname()
        before = ConnStats(**link.stats.as_dict())
        # what was sent, from the generator: the vehicle's own intact frames come out, every other
        # intact frame is foreign
        expect_in = [f for who, sysid, _, intact in sends if who == "vehicle" and sysid == VSYS for f in intact]
        expect_foreign = sum(len(intact) for _, _, _, intact in sends) - len(expect_in)
        got = deliver(link, [(vsock if who == "vehicle" else intruder, data) for who, _, data, _ in sends])
        st_ = link.stats
        assert all(m.get_srcSystem() == VSYS for m in got)
        assert [bytes(m.get_msgbuf()) for m in got] == expect_in  # byte for byte, in order
        assert st_.foreign - before.foreign == expect_foreign
        assert st_.accepted - before.accepted == len(got) and st_.unlocked == before.unlocked
        assert st_.frames - before.frames == len(got) + expect_foreign  # every valid frame: taken or foreign
        assert st_.bytes - before.bytes == sum(len(d) for _, _, d, _ in sends)
        event(f"foreign {expect_foreign > 0}, kept {len(got) > 0}")


def test_before_locking_only_an_autopilot_heartbeat_is_taken_and_the_rest_is_counted() -> None:
    """No vehicle yet: telemetry, a GCS's heartbeat, a companion's heartbeat are not taken (and counted);
    the first autopilot heartbeat locks; with udpout, frames from anywhere but the vehicle are foreign."""
    mav_v, mav_gcs = m2.MAVLink(None, VSYS, VCOMP), m2.MAVLink(None, 255, 190)
    att = m2.MAVLink_attitude_message(10, 0, 0, 0, 0, 0, 0)
    gcs_hb = m2.MAVLink_heartbeat_message(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
    onboard_hb = m2.MAVLink_heartbeat_message(m2.MAV_TYPE_ONBOARD_CONTROLLER, m2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
    hb = m2.MAVLink_heartbeat_message(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
    with udp_rig() as (link, vsock, intruder):
        got = deliver(link, [(vsock, att.pack(mav_v)), (intruder, gcs_hb.pack(mav_gcs)),
                             (intruder, onboard_hb.pack(mav_gcs))])
        assert got == [] and link.vehicle is None
        assert link.stats.frames == 3 and link.stats.unlocked == 3 and link.stats.foreign == 0
        got = deliver(link, [(vsock, hb.pack(mav_v)), (vsock, att.pack(mav_v))])
        assert [m.get_type() for m in got] == ["HEARTBEAT", "ATTITUDE"] and link.vehicle.sysid == VSYS
    with udp_rig(remote=True) as (link, vsock, intruder):
        got = deliver(link, [(intruder, hb.pack(m2.MAVLink(None, VSYS, VCOMP))), (vsock, hb.pack(mav_v))])
        assert len(got) == 1 and link.vehicle.address == vsock.getsockname() and link.stats.foreign == 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(pytest.main([__file__, "-q"]))
