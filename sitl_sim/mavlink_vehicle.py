"""The vehicle side of the MAVLink contract (SPEC §8): messages <-> commander, with frame conversion.

Incoming setpoints are validated (NaN, Inf, out of range -> rejected with a reason, never applied)
and converted NED/FRD -> ENU/FLU; outgoing telemetry is the truth converted ENU/FLU -> NED/FRD, all
through :mod:`controller.frames`. No sockets here (see :mod:`sitl_sim.link`).
"""

from __future__ import annotations

import math
from collections.abc import Collection

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge.framing import param_to_wire
from controller import frames
from sitl_sim import kernels
from sitl_sim.autopilot import OffboardSetpoint
from sitl_sim.plant import VehicleState

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK)
IGNORE_ROLL_RATE = 1
IGNORE_PITCH_RATE = 2
IGNORE_YAW_RATE = 4
IGNORE_THRUST = 64
IGNORE_ATTITUDE = 128

MAX_BODY_RATE = 20.0  # [rad/s] beyond which a rate setpoint is rejected as nonsense

_SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)

CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)

STREAMED = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
}


def finite(*values: float) -> bool:
    """Whether every value is a finite number."""
    return all(math.isfinite(v) for v in values)


def decode_attitude_target(msg: mavlink2.MAVLink_set_attitude_target_message) -> OffboardSetpoint | str:
    """SET_ATTITUDE_TARGET (PX4 semantics) -> setpoint in ENU/FLU, or the reason it is rejected."""
    mask = int(msg.type_mask)
    thrust = None
    if not mask & IGNORE_THRUST:
        if not finite(msg.thrust) or not 0.0 <= msg.thrust <= 1.0:
            return f"thrust {msg.thrust} outside 0..1"
        thrust = float(msg.thrust)
    attitude = None
    if not mask & IGNORE_ATTITUDE:
        if not all(map(math.isfinite, msg.q)):
            return "quaternion not finite"
        q = np.asarray(msg.q, dtype=float)
        n = math.sqrt(q.dot(q))  # (np.linalg.norm's arithmetic without its checks)
        if not 0.9 <= n <= 1.1:
            return f"quaternion norm {n:.3g} is not 1"
        attitude = frames.quat_ned_frd_to_enu_flu([v / n for v in q.tolist()])  # (q / n, in floats)
    rates = None
    if (mask & 7) != 7:
        frd = np.array(
            [
                0.0 if mask & IGNORE_ROLL_RATE else msg.body_roll_rate,
                0.0 if mask & IGNORE_PITCH_RATE else msg.body_pitch_rate,
                0.0 if mask & IGNORE_YAW_RATE else msg.body_yaw_rate,
            ]
        )
        if not np.all(np.isfinite(frd)) or np.max(np.abs(frd)) > MAX_BODY_RATE:
            return f"body rates {frd.tolist()} not finite or above {MAX_BODY_RATE} rad/s"
        rates = frames.frd_to_flu(frd)
    return OffboardSetpoint("attitude", int(msg.time_boot_ms), thrust=thrust, attitude=attitude, rates=rates)


def decode_actuator_target(msg: mavlink2.MAVLink_set_actuator_control_target_message) -> OffboardSetpoint | str:
    """SET_ACTUATOR_CONTROL_TARGET group 0 (roll, pitch, yaw torque -1..1 in FRD; thrust 0..1)."""
    if msg.group_mlx != 0:
        return f"actuator group {msg.group_mlx} unsupported (only group 0)"
    c = [float(v) for v in msg.controls[:4]]
    if not finite(*c):
        return "actuator controls not finite"
    if max(abs(c[0]), abs(c[1]), abs(c[2])) > 1.0 or not 0.0 <= c[3] <= 1.0:
        return f"actuator controls {c} outside -1..1 / thrust 0..1"
    torque = np.array(frames.frd_to_flu_floats(*c[:3]))
    return OffboardSetpoint("actuator", int(msg.time_usec // 1000), thrust=c[3], torque=torque)


#: The telemetry :func:`telemetry` builds, in its order (the firmwares' streams choose among them)
TELEMETRY = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,
)


def telemetry_fields(state: VehicleState, t_ms: int, gravity: float,
                     wanted: Collection[int] | None = None) -> list[tuple[type, tuple]]:
    """(message class, its constructor's arguments) of ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and
    HIGHRES_IMU for the truth ``state`` (those of their ids in ``wanted`` only, in this order; None: all)."""
    if wanted is not None and not wanted:
        return []  # (none due: nothing computed)
    f = np.empty(19)
    kernels.ned_telemetry(state.quaternion, state.body_rates, state.position, state.velocity, state.acceleration,
                          gravity, f)
    v = f.tolist()
    p_, q_, r_ = v[3], v[4], v[5]
    ids = TELEMETRY if wanted is None else [mid for mid in TELEMETRY if mid in wanted]
    out = []
    for mid in ids:
        if mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            out.append((mavlink2.MAVLink_attitude_message, (t_ms, v[0], v[1], v[2], p_, q_, r_)))
        elif mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            out.append((mavlink2.MAVLink_attitude_quaternion_message,
                        (t_ms, v[6], v[7], v[8], v[9], p_, q_, r_, [0.0] * 4)))
        elif mid == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            out.append((mavlink2.MAVLink_local_position_ned_message, (t_ms, v[10], v[11], v[12], v[13], v[14], v[15])))
        else:
            out.append((mavlink2.MAVLink_highres_imu_message, (
                t_ms * 1000, v[16], v[17], v[18], p_, q_, r_, 0.0, 0.0, 0.0,
                0.0, 0.0, float(state.position[2]), 20.0, 0b111111, 0)))
    return out


#: [deg, deg, m] where a vehicle's local origin is on the globe, for HIL_STATE_QUATERNION (PX4 SIH's default home)
GEO_ORIGIN = (47.397742, 8.545594, 488.0)
EARTH_RADIUS = 6378137.0  # [m] WGS-84 equatorial; a flat earth about the origin (cm over a flight's km)


def hil_state_quaternion(state: VehicleState, gravity: float) -> mavlink2.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION of the *truth* (not the estimator's output): as PX4 SIH sends its ground truth
    (src/modules/mavlink/streams/HIL_STATE_QUATERNION.hpp at 752ecd3d): attitude (NED/FRD), body rates,
    lat/lon [1e-7 deg] and alt [mm] about :data:`GEO_ORIGIN`, velocity NED [cm/s]; time_usec and the
    accelerations left 0, as PX4 leaves them. For judging an estimator afterwards, never for control."""
    f = np.empty(19)
    kernels.ned_telemetry(state.quaternion, state.body_rates, state.position, state.velocity, state.acceleration,
                          gravity, f)
    v = f.tolist()
    lat0, lon0, alt0 = GEO_ORIGIN
    north, east, down = v[10], v[11], v[12]
    lat = lat0 + math.degrees(north / EARTH_RADIUS)
    lon = lon0 + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(lat0))))

    def cm(x: float) -> int:
        return max(-32768, min(32767, round(100.0 * x)))

    return mavlink2.MAVLink_hil_state_quaternion_message(
        0, [v[6], v[7], v[8], v[9]], v[3], v[4], v[5], round(lat * 1e7), round(lon * 1e7), round((alt0 - down) * 1e3),
        cm(v[13]), cm(v[14]), cm(v[15]), 0, 0, 0, 0, 0)


def telemetry(state: VehicleState, t_ms: int, gravity: float,
              wanted: Collection[int] | None = None) -> list[mavlink2.MAVLink_message]:
    """The messages of :func:`telemetry_fields`."""
    return [cls(*fields) for cls, fields in telemetry_fields(state, t_ms, gravity, wanted)]


def sys_status(errors_comm: int, load_permille: int, prearm_present: bool = False,
               ready: bool = True, fence_health: bool = False) -> mavlink2.MAVLink_sys_status_message:
    """SYS_STATUS. The pre-arm bit: PX4 sets it only in health, once it may arm (measured on PX4 SITL;
    docs/conformance/px4-752ecd3d.json); ArduPilot marks it present and enabled too
    (``prearm_present``), healthy once its checks pass. ``fence_health``: ArduPilot sets the geofence bit
    in health whenever the fence has not failed, present or not (a ground station reads its absence
    as a breach: MAVProxy says "fence breach")."""
    bit = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    present = _SENSORS | (bit if prearm_present else 0)
    health = _SENSORS | (bit if ready else 0) | (mavlink2.MAV_SYS_STATUS_GEOFENCE if fence_health else 0)
    return mavlink2.MAVLink_sys_status_message(
        present, present, health, min(load_permille, 1000), 0xFFFF, -1, -1, 0, min(errors_comm, 0xFFFF), 0, 0, 0, 0
    )


FTP_ACK, FTP_NAK = 128, 129  # MAVLink FTP opcodes of a reply
FTP_RESET_SESSIONS, FTP_TERMINATE_SESSION = 2, 1
FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 7, 10
FTP_FILE_OPS = (3, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15, 16)  # list, open, read, create, remove, ... (by path)


def ftp_reply(msg: mavlink2.MAVLink_file_transfer_protocol_message) -> mavlink2.MAVLink_file_transfer_protocol_message:
    """The answer to a MAVLink FTP request of a vehicle that has no files: session resets acknowledged,
    every file operation refused with FileNotFound, anything else UnknownCommand. A ground station then
    falls back to the parameter protocol at once instead of waiting for FTP to time out."""
    req = bytes(msg.payload)
    seq = int.from_bytes(req[0:2], "little")
    session, opcode = req[2], req[3]
    if opcode in (FTP_RESET_SESSIONS, FTP_TERMINATE_SESSION):
        reply, size, data = FTP_ACK, 0, b""
    else:
        err = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_FILE_OPS else FTP_ERR_UNKNOWN_COMMAND
        reply, size, data = FTP_NAK, 1, bytes([err])
    payload = ((seq + 1) & 0xFFFF).to_bytes(2, "little") + bytes([session, reply, size, opcode, 0, 0]) + req[8:12] + data
    return mavlink2.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                           list(payload.ljust(251, b"\0")))


def extended_sys_state(on_ground: bool, landing: bool) -> mavlink2.MAVLink_extended_sys_state_message:
    """EXTENDED_SYS_STATE: on the ground, landing, or in the air."""
    if on_ground:
        landed = mavlink2.MAV_LANDED_STATE_ON_GROUND
    elif landing:
        landed = mavlink2.MAV_LANDED_STATE_LANDING
    else:
        landed = mavlink2.MAV_LANDED_STATE_IN_AIR
    return mavlink2.MAVLink_extended_sys_state_message(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed)


def statustext(text: str, severity: int) -> mavlink2.MAVLink_statustext_message:
    return mavlink2.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50])


def autopilot_version(sysid: int) -> mavlink2.MAVLink_autopilot_version_message:
    # flight_sw_version 1.15.0 release (PX4 packs major.minor.patch.type in bytes)
    return mavlink2.MAVLink_autopilot_version_message(
        CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, sysid
    )


def param_value(name: str, value: float, count: int, index: int, ptype: int = mavlink2.MAV_PARAM_TYPE_REAL32,
                bytewise: bool = False) -> mavlink2.MAVLink_param_value_message:
    """PARAM_VALUE; an integer travels as its number in the float (ArduPilot) or, ``bytewise``, as its
    bytes (PX4: what its parameter manager sends, bridge.framing.param_to_wire)."""
    return mavlink2.MAVLink_param_value_message(name.encode("ascii"), param_to_wire(value, ptype, bytewise), ptype,
                                                count, index)


def param_id(raw: bytes | str) -> str:
    """A PARAM_* param_id field as text (NUL padding removed)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


