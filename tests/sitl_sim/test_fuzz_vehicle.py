"""Property-based fuzzing of the vehicle's MAVLink input path, in process and without its loop.

Valid frames (correct CRC, packed by pymavlink) of every message the vehicle handles, with fields
drawn from float32 specials (NaN, ±Inf, ±FLT_MAX, subnormals, -0.0) and integers over their full
wire ranges, and mutated frames (bit flips, truncation, inserted bytes, wrong CRC, garbage between
concatenated frames) go through ``UdpEndpoint.parse_datagram`` and ``SitlServer._handle`` of a
fresh vehicle (no traffic: every frame the vehicle sends is captured). Checked after every frame:
nothing raises; the commander only ever holds finite, in-range setpoints and commands; parameters
stay finite and inside their bounds; and the link counters account for what was dropped, frame by
frame (an independent oracle says which counter each frame must move).

The random-datagram property of ``parse_datagram`` itself lives in ``test_server.py``.
"""

from __future__ import annotations

import math
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m2

from sitl_sim import mavlink_vehicle as mv
from sitl_sim.firmware.px4 import SUPPORTED_MODES, FlightMode
from sitl_sim.link import UdpEndpoint, free_udp_port
from sitl_sim.params import ParamTable
from sitl_sim.plant import ActuatorCommand, ActuatorMode
from sitl_sim.server import SitlConfig, SitlServer
from sitl_sim.vehicle import load_vehicle

SYSID, COMPID = 1, 1
F32_MAX = 3.4028234663852886e38
F32_SPECIALS = (
    math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e30, -1e30, 1e9, -1e9,
    1.401298464324817e-45, -1.401298464324817e-45, 1.1754942106924411e-38,  # subnormals
    0.0, -0.0, 1.0, -1.0, 0.5, 1.0000001, -1e-7, 1.1, 20.000002, -20.000002,
)
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# commands the vehicle knows, and some it does not (PX4 knows them) for the 'unsupported' path
KNOWN_COMMANDS = (
    m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_CMD_DO_SET_MODE, m2.MAV_CMD_NAV_LAND, m2.MAV_CMD_REQUEST_MESSAGE,
    m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
)
OTHER_COMMANDS = (
    m2.MAV_CMD_DO_SET_HOME, m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, m2.MAV_CMD_DO_REPOSITION,
    m2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, m2.MAV_CMD_SET_MESSAGE_INTERVAL, m2.MAV_CMD_DO_MOTOR_TEST,
    m2.MAV_CMD_DO_FLIGHTTERMINATION,
)
HANDLED = {
    m2.MAVLINK_MSG_ID_HEARTBEAT, m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, m2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
    m2.MAVLINK_MSG_ID_COMMAND_LONG, m2.MAVLINK_MSG_ID_COMMAND_INT, m2.MAVLINK_MSG_ID_SET_MODE,
    m2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, m2.MAVLINK_MSG_ID_PARAM_REQUEST_READ, m2.MAVLINK_MSG_ID_PARAM_SET,
    m2.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
}


# ---------------------------------------------------------------------- field strategies
def f32() -> st.SearchStrategy[float]:
    """Any float32 on the wire, the specials often."""
    return st.one_of(st.sampled_from(F32_SPECIALS), st.floats(width=32))


_INT_BITS = {"int8_t": (8, True), "uint8_t": (8, False), "int16_t": (16, True), "uint16_t": (16, False),
             "int32_t": (32, True), "uint32_t": (32, False), "int64_t": (64, True), "uint64_t": (64, False)}


def full_range(kind: str) -> st.SearchStrategy[int]:
    """Every value of a MAVLink integer type, the edges often."""
    bits, signed = _INT_BITS[kind]
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    return st.one_of(st.sampled_from((lo, hi, 0, 1, min(hi, 255))), st.integers(lo, hi))


def field_strategy(kind: str, length: int) -> st.SearchStrategy:
    if kind == "char":
        return st.binary(max_size=length)
    if kind == "float":
        one = f32()
    elif kind == "double":
        one = st.floats()
    else:
        one = full_range(kind)
    return st.lists(one, min_size=length, max_size=length) if length else one


def message(cls: type, **overrides: st.SearchStrategy) -> st.SearchStrategy[m2.MAVLink_message]:
    """A message of ``cls`` with every field over its full wire range unless overridden."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths are in wire order
    fields = {name: overrides.get(name, field_strategy(kind, lengths[name]))
              for name, kind in zip(cls.fieldnames, cls.fieldtypes)}
    return st.builds(cls, **fields)


def target() -> st.SearchStrategy[int]:
    """Mostly us or broadcast, sometimes anyone."""
    return st.one_of(st.just(SYSID), st.just(SYSID), st.just(0), full_range("uint8_t"))


def unit_quaternion() -> st.SearchStrategy[list[float]]:
    def unit(q: list[float]) -> list[float]:
        n = float(np.linalg.norm(q))
        return [1.0, 0.0, 0.0, 0.0] if n < 0.1 else [v / n for v in q]

    return st.lists(st.floats(-1, 1), min_size=4, max_size=4).map(unit)


def quaternion() -> st.SearchStrategy[list[float]]:
    """Unit, just inside or outside the accepted norm band (0.9..1.1), zero, or anything."""
    scaled = st.tuples(unit_quaternion(), st.sampled_from((0.89, 0.91, 1.09, 1.11, 0.0, 2.0))).map(
        lambda a: [v * a[1] for v in a[0]])
    return st.one_of(unit_quaternion(), unit_quaternion(), scaled, st.lists(f32(), min_size=4, max_size=4))


def _names() -> list[str]:
    """The vehicle's parameter names."""
    return ParamTable.for_vehicle(load_vehicle(), 0.01).names()


def param_id() -> st.SearchStrategy[bytes]:
    names = [n.encode() for n in _names()]
    return st.one_of(st.sampled_from(names), st.sampled_from(names), st.sampled_from(names).map(bytes.lower),
                     st.binary(max_size=16), st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ_", max_size=16).map(str.encode))


@st.composite
def poisoned(draw: st.DrawFn, base: st.SearchStrategy[m2.MAVLink_message]) -> m2.MAVLink_message:
    """A plausible message with one to three of its fields (or array elements) replaced by any
    value of their wire type: float32 specials, integer extremes."""
    msg = draw(base)
    cls = type(msg)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    slots = [(name, kind, i) for name, kind in zip(cls.fieldnames, cls.fieldtypes) if kind != "char"
             for i in (range(lengths[name]) if lengths[name] else [None])]
    for _ in range(draw(st.integers(1, 3))):
        name, kind, i = draw(st.sampled_from(slots))
        value = draw(field_strategy(kind, 0))
        if i is None:
            setattr(msg, name, value)
        else:
            setattr(msg, name, [value if j == i else v for j, v in enumerate(getattr(msg, name))])
    return msg


MEANINGFUL = st.sampled_from((0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 129.0, 148.0, 30.0, 31.0, 32.0, 21196.0, 0.5))
COMMAND = st.one_of(st.sampled_from(KNOWN_COMMANDS), st.sampled_from(KNOWN_COMMANDS), st.sampled_from(OTHER_COMMANDS),
                    full_range("uint16_t"))
COMPONENT = st.one_of(st.just(COMPID), st.just(COMPID), st.just(0), full_range("uint8_t"))


def plausible_messages() -> list[st.SearchStrategy[m2.MAVLink_message]]:
    """Each message type the vehicle handles, with values a companion could send (many accepted)."""
    rate = st.floats(-20, 20, width=32)
    mask = st.sampled_from((0, 7, 64, 128, 71, 135, 192, 199, 255, 1, 2, 4))
    control = st.floats(-1, 1, width=32)
    modes = st.sampled_from([m.custom_mode for m in FlightMode])
    return [
        message(m2.MAVLink_set_attitude_target_message, target_system=target(), target_component=COMPONENT,
                type_mask=mask, q=unit_quaternion(), body_roll_rate=rate, body_pitch_rate=rate,
                body_yaw_rate=rate, thrust=st.floats(0, 1, width=32)),
        message(m2.MAVLink_set_actuator_control_target_message, target_system=target(), target_component=COMPONENT,
                group_mlx=st.just(0), controls=st.lists(control, min_size=4, max_size=4).map(
                    lambda c: c[:3] + [abs(c[3])] + [0.0] * 4)),
        message(m2.MAVLink_command_long_message, target_system=target(), target_component=COMPONENT,
                command=COMMAND, confirmation=st.just(0), **{f"param{i}": MEANINGFUL for i in range(1, 8)}),
        message(m2.MAVLink_command_int_message, target_system=target(), target_component=COMPONENT, command=COMMAND,
                **{f"param{i}": MEANINGFUL for i in range(1, 5)}),
        message(m2.MAVLink_set_mode_message, target_system=target(), base_mode=st.just(1), custom_mode=modes),
        message(m2.MAVLink_param_request_list_message, target_system=target(), target_component=COMPONENT),
        message(m2.MAVLink_param_request_read_message, target_system=target(), target_component=COMPONENT,
                param_id=param_id(), param_index=st.sampled_from((-1, -1, 0, 11, 12))),
        message(m2.MAVLink_param_set_message, target_system=target(), target_component=COMPONENT,
                param_id=param_id(), param_value=st.floats(-1, 130, width=32), param_type=st.just(9)),
        message(m2.MAVLink_heartbeat_message),
    ]


def handled_messages() -> st.SearchStrategy[m2.MAVLink_message]:
    """Every message type the vehicle handles: plausible, plausible with some fields poisoned, or
    every field over its full wire range (special quaternions, target ids and commands mixed in)."""
    plausible = plausible_messages()
    fuzzed = [
        message(m2.MAVLink_set_attitude_target_message, target_system=target(), q=quaternion()),
        message(m2.MAVLink_set_actuator_control_target_message, target_system=target()),
        message(m2.MAVLink_command_long_message, target_system=target(), command=COMMAND),
        message(m2.MAVLink_command_int_message, target_system=target(), command=COMMAND),
        message(m2.MAVLink_set_mode_message, target_system=target()),
        message(m2.MAVLink_param_request_read_message, target_system=target(), param_id=param_id()),
        message(m2.MAVLink_param_set_message, target_system=target(), param_id=param_id()),
    ]
    # .map() keeps each group one branch of the outer one_of (hypothesis flattens nested one_of)
    return st.one_of(st.one_of(plausible).map(lambda m: m), st.one_of(plausible).map(lambda m: m),
                     st.one_of([poisoned(b) for b in plausible]).map(lambda m: m),
                     st.one_of([poisoned(b) for b in plausible]).map(lambda m: m),
                     st.one_of(fuzzed).map(lambda m: m))


_OTHER_CLASSES = [m2.MAVLink_manual_control_message, m2.MAVLink_set_position_target_local_ned_message,
                  m2.MAVLink_attitude_message, m2.MAVLink_command_ack_message, m2.MAVLink_timesync_message,
                  m2.MAVLink_rc_channels_override_message, m2.MAVLink_statustext_message,
                  m2.MAVLink_param_value_message, m2.MAVLink_mission_request_list_message,
                  m2.MAVLink_set_home_position_message]


HANDLED_MESSAGES = handled_messages()
# mostly handled messages; some the vehicle does not take (they must count as unsupported)
ANY_MESSAGE = st.one_of(HANDLED_MESSAGES, HANDLED_MESSAGES, HANDLED_MESSAGES, HANDLED_MESSAGES,
                        st.one_of([message(cls) for cls in _OTHER_CLASSES]).map(lambda m: m))


SENDER = st.tuples(st.one_of(st.just(245), st.just(245), full_range("uint8_t")),
                   st.one_of(st.just(191), full_range("uint8_t")))


@st.composite
def wire_frames(draw: st.DrawFn) -> tuple[m2.MAVLink_message, bytes]:
    """(message, its frame) packed by a sender with a random (sysid, compid); MAVLink 1 sometimes."""
    msg = draw(ANY_MESSAGE)
    src, comp = draw(SENDER)
    mav = m2.MAVLink(None, src, comp)
    mav.seq = draw(full_range("uint8_t"))
    v1 = msg.get_msgId() < 256 and draw(st.integers(0, 4)) == 0
    return msg, msg.pack(mav, force_mavlink1=v1)


# ---------------------------------------------------------------------- the vehicle under test
_warm: list[SitlServer] = []


@contextmanager
def vehicle(**kw: object) -> Iterator[tuple[SitlServer, list[m2.MAVLink_message], list[ActuatorCommand]]]:
    """A fresh vehicle whose sends are captured (and packed, as a real send would) and whose
    commander's commands are recorded."""
    if not _warm:  # the first SitlServer compiles the kernels; later ones take about a millisecond
        _warm.append(SitlServer(SitlConfig(local=("127.0.0.1", 0), remote=("127.0.0.1", free_udp_port()))))
        _warm[0].close()
    server = SitlServer(SitlConfig(local=("127.0.0.1", 0), remote=("127.0.0.1", free_udp_port()), **kw))
    sent: list[m2.MAVLink_message] = []
    commands: list[ActuatorCommand] = []
    codec = m2.MAVLink(None, SYSID, COMPID)

    def capture(*msgs: m2.MAVLink_message) -> None:
        for msg in msgs:
            msg.pack(codec)  # an unpackable reply would raise inside the handler
        sent.extend(msgs)

    for link in server.links:
        link.send = capture  # type: ignore[method-assign]
    update = server.commander.update

    def record(*args: object) -> ActuatorCommand:
        cmd = update(*args)
        commands.append(cmd)
        return cmd

    server.commander.update = record  # type: ignore[method-assign]
    try:
        yield server, sent, commands
    finally:
        server.close()


COUNTERS = ("frames", "garbage_bytes", "bad_crc", "bad_signature", "bad_frames", "unknown_messages",
            "rejected_fields", "not_for_us", "disallowed_sender", "unsupported")


def counters(link: UdpEndpoint) -> dict[str, int]:
    return {k: getattr(link.stats, k) for k in COUNTERS}


def delta(before: dict[str, int], after: dict[str, int]) -> dict[str, int]:
    return {k: after[k] - before[k] for k in COUNTERS if after[k] != before[k]}


# ---------------------------------------------------------------------- invariants
def _finite(*values: object) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


def check_vehicle_invariants(server: SitlServer) -> None:
    """What the commander holds and the parameter table are always finite and in range."""
    c = server.commander
    assert c.mode in SUPPORTED_MODES
    assert _finite(c._thrust_norm) and 0.0 <= c._thrust_norm <= 1.0
    att = c._last_attitude
    if att is not None:
        assert att.kind == "attitude"
        assert att.thrust is None or (_finite(att.thrust) and 0.0 <= att.thrust <= 1.0)
        if att.attitude is not None:
            assert _finite(*att.attitude) and abs(np.linalg.norm(att.attitude) - 1.0) < 1e-9
        if att.rates is not None:
            assert _finite(*att.rates) and np.max(np.abs(att.rates)) <= mv.MAX_BODY_RATE
    act = c._last_actuator
    if act is not None:
        assert act.kind == "actuator" and act.thrust is not None and act.torque is not None
        assert _finite(act.thrust, *act.torque) and 0.0 <= act.thrust <= 1.0 and np.max(np.abs(act.torque)) <= 1.0
    if c._hold_target is not None:
        assert _finite(*c._hold_target, c._hold_yaw)
    for name in server.params.names():
        p = server.params.get(name)
        assert p is not None and _finite(p.value) and p.minimum <= p.value <= p.maximum, name


def check_command(server: SitlServer, cmd: ActuatorCommand) -> None:
    """A command the commander gave the plant: finite, thrust within the airframe's, unit attitude."""
    v = server.vehicle
    assert cmd.mode in ActuatorMode
    assert _finite(cmd.thrust) and 0.0 <= cmd.thrust <= v.thrust_max * (1 + 1e-9)
    if cmd.attitude is not None:
        assert _finite(*cmd.attitude) and abs(np.linalg.norm(cmd.attitude) - 1.0) < 1e-6
    if cmd.rates is not None:
        assert _finite(*cmd.rates) and np.max(np.abs(cmd.rates)) <= mv.MAX_BODY_RATE
    if cmd.torque is not None:
        assert _finite(*cmd.torque) and np.all(np.abs(cmd.torque) <= np.asarray(v.torque_max) * (1 + 1e-9))


# ---------------------------------------------------------------------- the oracle
def _att_valid(m: m2.MAVLink_message) -> bool:
    mask = m.type_mask
    if not mask & mv.IGNORE_THRUST and not (math.isfinite(m.thrust) and 0.0 <= m.thrust <= 1.0):
        return False
    if not mask & mv.IGNORE_ATTITUDE and not (_finite(*m.q) and 0.9 <= math.sqrt(sum(v * v for v in m.q)) <= 1.1):
        return False
    rates = [r for bit, r in zip((1, 2, 4), (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)) if not mask & bit]
    return all(math.isfinite(r) and abs(r) <= mv.MAX_BODY_RATE for r in rates)


def _act_valid(m: m2.MAVLink_message) -> bool:
    c = m.controls[:4]
    return (m.group_mlx == 0 and _finite(*c) and all(abs(v) <= 1.0 for v in c[:3]) and 0.0 <= c[3] <= 1.0)


def _mode_asked(base: float, main: float, sub: float) -> FlightMode | None:
    if not (math.isfinite(base) and math.isfinite(main)) or not int(base) & 1:
        return None
    sub_i = int(sub) if math.isfinite(sub) else 0
    key = (int(main), sub_i if int(main) == 4 else 0)
    return next((m for m in FlightMode if m.value == key), None)


def _acks(sent: list[m2.MAVLink_message]) -> list[m2.MAVLink_message]:
    return [m for m in sent if m.get_msgId() == m2.MAVLINK_MSG_ID_COMMAND_ACK]


def _param_values(sent: list[m2.MAVLink_message]) -> list[m2.MAVLink_message]:
    return [m for m in sent if m.get_msgId() == m2.MAVLINK_MSG_ID_PARAM_VALUE]


def handle_and_check(server: SitlServer, sent: list[m2.MAVLink_message], msg: m2.MAVLink_message) -> None:
    """Hand one decoded frame to the vehicle and check the outcome against the oracle."""
    link, c = server.main, server.commander
    before = counters(link)
    att0, act0, armed0, mode0 = c._last_attitude, c._last_actuator, c.armed, c.mode
    ready0 = server._step_ready
    params0 = {n: server.params[n] for n in server.params.names()}
    n_sent = len(sent)
    server._handle(link, msg)  # nothing may escape
    new = sent[n_sent:]
    acks = _acks(new)
    event(f"{msg.get_type()}: {acks[0].result if acks else ','.join(delta(before, counters(link))) or 'taken'}")
    d = delta(before, counters(link))
    mid = msg.get_msgId()
    allow, allow_comp = server.cfg.allow_sysids, server.cfg.allow_compids
    target_ok = getattr(msg, "target_system", 0) in (0, SYSID)
    sender_ok = ((allow is None or msg.get_srcSystem() in allow)
                 and (allow_comp is None or msg.get_srcComponent() in allow_comp))
    gate = {} if target_ok and sender_ok else {"not_for_us": 1} if not target_ok else {"disallowed_sender": 1}

    def unchanged_setpoints() -> None:
        assert c._last_attitude is att0 and c._last_actuator is act0

    if mid == m2.MAVLINK_MSG_ID_HEARTBEAT:
        assert d == {} and new == [] and (c.armed, c.mode) == (armed0, mode0)
        unchanged_setpoints()
    elif mid in (m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, m2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET):
        attitude = mid == m2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
        if gate:
            assert d == gate
            unchanged_setpoints()
            return check_vehicle_invariants(server)
        valid = _att_valid(msg) if attitude else _act_valid(msg)
        assert d == ({} if valid else {"rejected_fields": 1}), (d, msg)
        stamp = msg.time_boot_ms if attitude else msg.time_usec // 1000
        if stamp >= server.t_ms and valid or stamp == server.t_ms:  # a rejected one: only the step it is for
            assert server._step_ready
        else:
            assert server._step_ready == ready0, "a setpoint answered a step it is not stamped for"
        if valid:
            held = c._last_attitude if attitude else c._last_actuator
            assert held is not (att0 if attitude else act0) and held.stamp_ms == stamp
        else:
            unchanged_setpoints()
    elif mid in (m2.MAVLINK_MSG_ID_COMMAND_LONG, m2.MAVLINK_MSG_ID_COMMAND_INT):
        if not gate and msg.target_component not in (0, COMPID):
            gate = {"not_for_us": 1}
        if gate:
            assert d == gate and _acks(new) == []
            unchanged_setpoints()
            return check_vehicle_invariants(server)
        acks = _acks(new)
        assert len(acks) == 1 and acks[0].command == msg.command
        assert (acks[0].target_system, acks[0].target_component) == (msg.get_srcSystem(), msg.get_srcComponent())
        result, cmd = acks[0].result, msg.command
        unchanged_setpoints()
        if cmd == m2.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 not in (0.0, 1.0):
                assert d == {"rejected_fields": 1} and result == m2.MAV_RESULT_DENIED and c.armed == armed0
            else:
                assert d == {} and result in (m2.MAV_RESULT_ACCEPTED, m2.MAV_RESULT_TEMPORARILY_REJECTED)
                if result == m2.MAV_RESULT_ACCEPTED:
                    assert c.armed == (msg.param1 == 1.0)
        elif cmd == m2.MAV_CMD_DO_SET_MODE:
            asked = _mode_asked(msg.param1, msg.param2, msg.param3)
            assert d == {}
            if asked is None or asked not in SUPPORTED_MODES:
                assert result == m2.MAV_RESULT_UNSUPPORTED and c.mode is mode0
            elif result == m2.MAV_RESULT_ACCEPTED:
                assert c.mode is asked
            else:
                assert asked is FlightMode.OFFBOARD and result == m2.MAV_RESULT_TEMPORARILY_REJECTED
        elif cmd == m2.MAV_CMD_NAV_LAND:
            assert d == {} and result == m2.MAV_RESULT_ACCEPTED and c.mode is FlightMode.AUTO_LAND
        elif cmd in (m2.MAV_CMD_REQUEST_MESSAGE, m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = 148 if cmd == m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else msg.param1
            versions = [m for m in new if m.get_msgId() == m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION]
            assert d == {}
            if wanted == 148:
                assert result == m2.MAV_RESULT_ACCEPTED and len(versions) == 1
            else:
                assert versions == []
                assert result == (m2.MAV_RESULT_ACCEPTED if wanted in mv.STREAMED else m2.MAV_RESULT_DENIED)
        elif cmd == m2.MAV_CMD_SET_MESSAGE_INTERVAL:
            # PX4 takes it for the messages it streams (interval -1 stops one, 0 restores its default)
            whole = math.isfinite(msg.param1) and math.isfinite(msg.param2) and msg.param1 == int(msg.param1)
            if not whole:
                assert d == {"rejected_fields": 1} and result == m2.MAV_RESULT_DENIED
            else:
                assert d == {}
                assert result == (m2.MAV_RESULT_ACCEPTED if int(msg.param1) in mv.TELEMETRY else m2.MAV_RESULT_DENIED)
            assert (c.armed, c.mode) == (armed0, mode0)
        else:
            assert d == {"unsupported": 1} and result == m2.MAV_RESULT_UNSUPPORTED
            assert (c.armed, c.mode) == (armed0, mode0)
    elif mid == m2.MAVLINK_MSG_ID_SET_MODE:
        assert d == gate
        unchanged_setpoints()
        if gate:
            assert c.mode is mode0
        else:
            asked = _mode_asked(msg.base_mode, (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
            assert c.mode is mode0 or c.mode is asked
    elif mid in (m2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, m2.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                 m2.MAVLINK_MSG_ID_PARAM_SET):
        values = _param_values(new)
        names = server.params.names()
        if gate:
            assert d == gate and values == []
        elif mid == m2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            assert d == {} and [v.param_index for v in values] == list(range(len(names)))
        else:
            name = msg.param_id.split("\x00", 1)[0].strip()
            if mid == m2.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
                i = msg.param_index
                known = 0 <= i < len(names) if i >= 0 else name in names
                assert d == ({} if known else {"rejected_fields": 1}) and len(values) == int(known)
            else:
                p = server.params.get(name)
                # PX4 takes an INT32's bytes from the float (bytewise); the other types as numbers
                int32 = p is not None and p.ptype == m2.MAV_PARAM_TYPE_INT32
                raw = struct.pack("<f", msg.param_value)
                value = float(struct.unpack("<i", raw)[0]) if int32 else float(msg.param_value)
                ok = (p is not None and p.writable and math.isfinite(value) and p.minimum <= value <= p.maximum
                      and (not p.integer or value == round(value))  # PX4's INT32 ones take whole numbers
                      and (p.choices is None or value in p.choices))  # the values this SITL models
                assert d == ({} if ok else {"rejected_fields": 1}), (d, name, value)

                def wire(v: float) -> bytes:
                    return struct.pack("<i", int(v)) if int32 else struct.pack("<f", v)

                if ok:
                    assert server.params[name] == value and values
                    assert struct.pack("<f", values[-1].param_value) == wire(value)
                elif p is not None:  # refused: the unchanged value is the answer (PX4)
                    assert server.params[name] == params0[name]
                    assert struct.pack("<f", values[-1].param_value) == wire(p.value)
                else:
                    assert values == []
        if not (mid == m2.MAVLINK_MSG_ID_PARAM_SET and not gate):
            assert {n: server.params[n] for n in names} == params0
    elif mid == m2.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
        # no files here: one reply, the request's sequence number + 1, an ACK (session reset) or a NAK
        unchanged_setpoints()
        replies = [m for m in new if m.get_msgId() == m2.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL]
        if gate:
            assert d == gate and replies == []
        else:
            assert d == {} and len(replies) == 1
            req, rep = bytes(msg.payload), bytes(replies[0].payload)
            assert int.from_bytes(rep[0:2], "little") == (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
            assert rep[3] in (128, 129) and rep[5] == req[3] and rep[2] == req[2]
            assert replies[0].target_system == msg.get_srcSystem()
    else:
        assert mid not in HANDLED
        assert d == {"unsupported": 1} and new == []
        unchanged_setpoints()
    check_vehicle_invariants(server)


def decode_one(server: SitlServer, frame: bytes) -> m2.MAVLink_message:
    """A valid frame through the vehicle's parser: exactly one message, the same bytes."""
    before = counters(server.main)
    msgs = server.main.parse_datagram(frame)
    assert len(msgs) == 1 and bytes(msgs[0].get_msgbuf()) == frame
    assert delta(before, counters(server.main)) == {"frames": 1}
    return msgs[0]


# ---------------------------------------------------------------------- valid frames, in sequences
def _go_offboard_armed(server: SitlServer, sent: list[m2.MAVLink_message]) -> None:
    """A well-behaved companion: 1.1 s of setpoints, then OFFBOARD and arm (so the fuzz meets a flying vehicle)."""
    mav = m2.MAVLink(None, 245, 191)
    for _ in range(110):
        frame = m2.MAVLink_set_attitude_target_message(server.t_ms, SYSID, COMPID, 7, [1, 0, 0, 0], 0, 0, 0,
                                                       0.6).pack(mav)
        for msg in server.main.parse_datagram(frame):
            server._handle(server.main, msg)
        server.step()
    for cmd, p1, p2 in ((m2.MAV_CMD_DO_SET_MODE, 1, 6), (m2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)):
        frame = m2.MAVLink_command_long_message(SYSID, COMPID, cmd, 0, p1, p2, 0, 0, 0, 0, 0).pack(mav)
        handle_and_check(server, sent, decode_one(server, frame))
    c = server.commander
    assert c.armed and c.mode is FlightMode.OFFBOARD


ACTIONS = st.one_of(
    wire_frames().map(lambda mf: ("frame", mf)),
    wire_frames().map(lambda mf: ("frame", mf)),
    wire_frames().map(lambda mf: ("frame", mf)),
    st.integers(1, 40).map(lambda n: ("steps", n)),
    st.just(("offboard_armed", None)),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actions=st.lists(ACTIONS, min_size=1, max_size=20),
       allow=st.sampled_from(((None, None), ((245,), None), ((245,), (191,)))))
def test_valid_frames_of_every_handled_message_are_handled_as_specified(actions, allow) -> None:
    """Sequences of valid frames (and steps of the vehicle, and a flying phase): the oracle holds
    for every frame, the commander's state and every command it gives stay finite and in range.
    Open to any sender, or (as uav-fly runs it) only to system 245 (component 191)."""
    with vehicle(model="paper", scenario="hover", allow_sysids=allow[0], allow_compids=allow[1]) as (
            server, sent, commands):
        for kind, arg in actions:
            if kind == "frame":
                _, frame = arg
                handle_and_check(server, sent, decode_one(server, frame))
            elif kind == "steps":
                for _ in range(arg):
                    server.step()
                    assert np.all(np.isfinite(server.plant.x))
            elif allow[1] is not None or allow[0] is None:  # the well-behaved companion is 245/191
                _go_offboard_armed(server, sent)
            for cmd in commands:
                check_command(server, cmd)
            commands.clear()


@settings(max_examples=200, deadline=None)
@given(param=st.sampled_from(_names()), value=f32())
def test_param_set_never_stores_an_invalid_value(param, value) -> None:
    """Every parameter, every float32 special: stored only if writable, finite and within bounds."""
    with vehicle() as (server, sent, _):
        frame = m2.MAVLink_param_set_message(SYSID, COMPID, param.encode(), value, 9).pack(m2.MAVLink(None, 245, 191))
        handle_and_check(server, sent, decode_one(server, frame))


_LEVEL = [1.0, 0.0, 0.0, 0.0]


@settings(max_examples=100, deadline=None)
@given(thrust=f32(), q=st.one_of(st.just(_LEVEL), st.lists(f32(), min_size=4, max_size=4)),
       rates=st.one_of(st.just([0.0, 0.0, 0.0]), st.lists(f32(), min_size=3, max_size=3)),
       controls=st.one_of(st.just([0.0, 0.0, 0.0, 0.5]), st.lists(f32(), min_size=4, max_size=4)))
@example(thrust=math.nan, q=_LEVEL, rates=[0.0, 0.0, 0.0], controls=[0.0, 0.0, math.nan, 0.5])
@example(thrust=0.5, q=[math.nan, 0.0, 0.0, 0.0], rates=[math.inf, 0.0, 0.0], controls=[0.0, 0.0, 0.0, math.inf])
def test_setpoints_with_any_special_float_are_rejected_or_finite_while_flying(thrust, q, rates, controls) -> None:
    """Armed in OFFBOARD: a setpoint with any float32 special is rejected (counted) or applied
    finite; the commands the plant then flies stay finite and in range. (The other fields are often
    valid, so that one special field alone must be what is refused: the mutation pass found a NaN
    thrust beside a valid quaternion was never drawn.)"""
    with vehicle(model="paper", scenario="hover") as (server, sent, commands):
        _go_offboard_armed(server, sent)
        mav = m2.MAVLink(None, 245, 191)
        for frame in (
            m2.MAVLink_set_attitude_target_message(server.t_ms, SYSID, COMPID, 0, q, *rates, thrust).pack(mav),
            m2.MAVLink_set_attitude_target_message(server.t_ms, SYSID, COMPID, 128, q, *rates, thrust).pack(mav),
            m2.MAVLink_set_actuator_control_target_message(server.t_ms * 1000, 0, SYSID, COMPID,
                                                           [*controls, 0, 0, 0, 0]).pack(mav),
        ):
            handle_and_check(server, sent, decode_one(server, frame))
            for _ in range(3):
                server.step()
        assert commands and all(np.isfinite(server.plant.x))
        for cmd in commands:
            check_command(server, cmd)


# ---------------------------------------------------------------------- mutated frames
def _bit_flip(frame: bytes, data: st.DataObject) -> bytes:
    i = data.draw(st.integers(0, len(frame) - 1))
    b = bytearray(frame)
    b[i] ^= 1 << data.draw(st.integers(0, 7))
    return bytes(b)


def _truncate(frame: bytes, data: st.DataObject) -> bytes:
    return frame[: data.draw(st.integers(0, len(frame) - 1))]


def _insert(frame: bytes, data: st.DataObject) -> bytes:
    i = data.draw(st.integers(1, len(frame) - 1))
    extra = data.draw(st.binary(min_size=1, max_size=3))
    return frame[:i] + extra + frame[i:]


def _wrong_crc(frame: bytes, data: st.DataObject) -> bytes:
    crc_at = 10 + frame[1] if frame[0] == 0xFD else 6 + frame[1]
    old = frame[crc_at : crc_at + 2]
    new = data.draw(st.binary(min_size=2, max_size=2).filter(lambda b: b != old))
    return frame[:crc_at] + new + frame[crc_at + 2 :]


MUTATIONS: dict[str, Callable[[bytes, st.DataObject], bytes]] = {
    "bit_flip": _bit_flip, "truncate": _truncate, "insert": _insert, "wrong_crc": _wrong_crc}


def _find_in_order(frames: list[bytes], data: bytes) -> bool:
    at = 0
    for f in frames:
        at = data.find(f, at)
        if at < 0:
            return False
        at += len(f)
    return True


@FAST
@given(frames=st.lists(wire_frames(), min_size=1, max_size=4), kind=st.sampled_from(sorted(MUTATIONS)),
       gaps=st.lists(st.binary(max_size=12), min_size=5, max_size=5), data=st.data())
def test_mutated_and_concatenated_frames_are_dropped_counted_and_never_swallow_good_ones(frames, kind, gaps,
                                                                                          data) -> None:
    """One frame of a datagram is mutated, garbage sits between the frames: the mutated frame is
    not decoded (unless its exact bytes are still there), every intact one is, in order; every
    byte is accounted for by the counters, and whatever is decoded is handled as specified."""
    k = data.draw(st.integers(0, len(frames) - 1))
    raw = [f for _, f in frames]
    mutated = MUTATIONS[kind](raw[k], data)
    parts = [raw[i] if i != k else mutated for i in range(len(raw))]
    datagram = gaps[0] + b"".join(p + g for p, g in zip(parts, gaps[1:]))
    with vehicle(model="paper", scenario="hover") as (server, sent, _):
        before = counters(server.main)
        msgs = server.main.parse_datagram(datagram)
        d = delta(before, counters(server.main))
        got = [bytes(m.get_msgbuf()) for m in msgs]
        # every byte is a frame, garbage, or the first byte of an unknown message id
        assert sum(map(len, got)) + d.get("garbage_bytes", 0) + d.get("unknown_messages", 0) == len(datagram)
        assert d.get("frames", 0) == len(msgs) and _find_in_order(got, datagram)
        intact = [raw[i] for i in range(len(raw)) if i != k]
        if set(got) <= set(raw):  # no CRC collision in the garbage or the mutated bytes (odds ~2^-16)
            assert not Counter(intact) - Counter(got), "an intact frame was swallowed"
            extra = Counter(got) - Counter(intact)
            if extra:  # the mutated frame survives only where its exact bytes still are (an insert at
                # its end, or the garbage after a truncation happening to complete it)
                assert list(extra.items()) == [(raw[k], 1)] and datagram.count(raw[k]) > intact.count(raw[k])
            if kind == "wrong_crc":
                assert d.get("bad_crc", 0) >= 1
        for m in msgs:
            handle_and_check(server, sent, m)


@settings(max_examples=150, deadline=None)
@given(frame=wire_frames(), kind=st.sampled_from(("unsigned", "wrong_key", "flipped", "good")), data=st.data())
def test_a_signing_vehicle_handles_only_intact_frames_signed_with_its_key(frame, kind, data) -> None:
    """With a signing key: unsigned frames, frames signed with another key and signed frames with
    any bit flipped are rejected and counted; an intact signed frame is handled as specified."""
    key = bytes(range(32))
    msg, unsigned = frame
    with vehicle(model="paper", scenario="hover", signing_key=key) as (server, sent, _):
        mav = m2.MAVLink(None, 245, 191)
        mav.signing.secret_key = bytes(32) if kind == "wrong_key" else key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        signed = msg.pack(mav)
        datagram = {"unsigned": unsigned, "wrong_key": signed, "flipped": _bit_flip(signed, data),
                    "good": signed}[kind]
        before = counters(server.main)
        msgs = server.main.parse_datagram(datagram)
        d = delta(before, counters(server.main))
        if kind == "good":
            assert [bytes(m.get_msgbuf()) for m in msgs] == [signed]
            handle_and_check(server, sent, msgs[0])
        else:
            assert msgs == [] and d.get("frames", 0) == 0
            assert d.get("bad_signature", 0) + d.get("bad_crc", 0) + d.get("bad_frames", 0) + d.get(
                "unknown_messages", 0) + d.get("garbage_bytes", 0) >= 1
            if kind in ("unsigned", "wrong_key"):
                assert d.get("bad_signature", 0) >= 1
        check_vehicle_invariants(server)


# ---------------------------------------------------------------------- the poll path (real socket)
def test_poll_path_counts_every_datagram_and_a_handler_exception_is_contained(monkeypatch) -> None:
    """Through the socket: every datagram and byte counted; an exception inside a handler (made
    here on purpose) is caught, counted as rejected_fields and said once in a STATUSTEXT."""
    import socket

    rng = np.random.default_rng(5)
    mav = m2.MAVLink(None, 245, 191)
    good = m2.MAVLink_set_attitude_target_message(0, SYSID, COMPID, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)
    datagrams = [bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)) for _ in range(40)]
    datagrams += [good[:-1], good[:5] + b"\x00" + good[5:], good]
    with vehicle(model="paper", scenario="hover") as (server, sent, _), \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for dgram in datagrams:
            s.sendto(dgram, server.main.local)
        end = time.monotonic() + 5.0
        while server.main.stats.datagrams < len(datagrams) and time.monotonic() < end:
            server._poll()
            time.sleep(0.001)
        st_ = server.main.stats
        assert st_.datagrams == len(datagrams) and st_.bytes == sum(map(len, datagrams))
        assert server.commander._last_attitude is not None  # the good frame got through
        check_vehicle_invariants(server)

        def boom(msg: m2.MAVLink_message) -> object:
            raise ZeroDivisionError("made by the test")

        monkeypatch.setattr(mv, "decode_attitude_target", boom)
        rejected = st_.rejected_fields
        for _ in range(3):
            s.sendto(good, server.main.local)
        end = time.monotonic() + 5.0
        while st_.rejected_fields < rejected + 3 and time.monotonic() < end:
            server._poll()
            time.sleep(0.001)
        assert st_.rejected_fields == rejected + 3
        server._flush_events()
        texts = [m.text for m in sent if m.get_msgId() == m2.MAVLINK_MSG_ID_STATUSTEXT]
        assert sum("Rejected SET_ATTITUDE_TARGET: ZeroDivisionError" in t for t in texts) == 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(pytest.main([__file__, "-q"]))
