"""Rotations and the one ENU/FLU <-> NED/FRD conversion of the project (SPEC §1).

Internally everything is ENU world / FLU body (REP-103), SI units, radians. MAVLink is
NED world / FRD body. Convert only at the MAVLink boundary, with these functions; both the
SITL's telemetry and the companion's link use this module, so there is one definition.

Conventions
-----------
- Euler angles ``eul = [phi, theta, psi]`` are ZYX (yaw, then pitch, then roll), so that
  ``R = Rz(psi) @ Ry(theta) @ Rx(phi)`` maps body vectors to world vectors (SPEC §2).
- Quaternions are ``[w, x, y, z]``, Hamilton convention, body -> world (the same rotation as R).
- Body rates ``omega`` are in the body frame; Euler rates are ``deul``: ``omega = W(eul) @ deul``.

Pure numpy, no I/O.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "wrap_pi",
    "euler_to_rotation",
    "rotation_to_euler",
    "euler_to_quaternion",
    "quaternion_to_euler",
    "quaternion_to_rotation",
    "rotation_to_quaternion",
    "quat_multiply",
    "quat_conjugate",
    "euler_rate_matrix",
    "body_rates_from_euler_rates",
    "euler_rates_from_body_rates",
    "enu_to_ned",
    "ned_to_enu",
    "flu_to_frd",
    "frd_to_flu",
    "quat_enu_flu_to_ned_frd",
    "quat_ned_frd_to_enu_flu",
    "euler_enu_flu_to_ned_frd",
    "euler_ned_frd_to_enu_flu",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
]

_SQRT_HALF = math.sqrt(0.5)


def wrap_pi(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle [rad] to (-pi, pi]."""
    if isinstance(angle, float):  # a scalar: Python's float % is numpy's mod (fmod, then the sign of 2 pi), to the bit
        return float(math.pi - ((math.pi - angle) % (2.0 * math.pi)))
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def euler_to_rotation(eul: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [rad] -> 3x3 rotation matrix body -> world (SPEC §2's R(vartheta))."""
    phi, theta, psi = eul
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [sp * ct, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def thrust_axis(eul: np.ndarray) -> np.ndarray:
    """R(ϑ) b_z, the body z axis in the world, for ZYX Euler angles [rad] of shape (..., 3) -> (..., 3)."""
    eul = np.asarray(eul, dtype=float)
    phi, theta, psi = eul[..., 0], eul[..., 1], eul[..., 2]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    return np.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct], axis=-1)


def rotation_to_euler(R: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix body -> world -> ZYX Euler angles [rad], theta in [-pi/2, pi/2]."""
    theta = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    phi = math.atan2(R[2, 1], R[2, 2])
    psi = math.atan2(R[1, 0], R[0, 0])
    return np.array([phi, theta, psi])


def euler_to_quaternion(eul: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [rad] -> unit quaternion [w, x, y, z] (body -> world)."""
    return np.array(euler_to_quaternion_floats(*np.asarray(eul, dtype=float).tolist()))  # (the same floats)


def euler_to_quaternion_floats(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """:func:`euler_to_quaternion` as four floats (w, x, y, z), for one message's fields."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return (
        cf * ct * cp + sf * st * sp,
        sf * ct * cp - cf * st * sp,
        cf * st * cp + sf * ct * sp,
        cf * ct * sp - sf * st * cp,
    )


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] (normalised here) -> 3x3 rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_to_euler(q: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] -> ZYX Euler angles [rad]."""
    return rotation_to_euler(quaternion_to_rotation(q))


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> unit quaternion [w, x, y, z] with w >= 0 (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of quaternions [w, x, y, z]."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion) [w, -x, -y, -z]."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def euler_rate_matrix(eul: np.ndarray) -> np.ndarray:
    """W(eul) with body rates ``omega = W @ deul`` for ZYX Euler angles (any body frame)."""
    phi, theta, _ = eul
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def body_rates_from_euler_rates(eul: np.ndarray, deul: np.ndarray) -> np.ndarray:
    """Euler rates [rad/s] -> body rates [rad/s] (same frame convention as ``eul``)."""
    return euler_rate_matrix(eul) @ np.asarray(deul, dtype=float)


def euler_rates_from_body_rates(eul: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Body rates [rad/s] -> Euler rates [rad/s]; singular at theta = ±pi/2 (SPEC's Euler limits)."""
    phi, theta, _ = eul
    cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
    p, q, r = omega.tolist() if type(omega) is np.ndarray else omega  # (floats: the same arithmetic, quicker)
    return np.array([p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """World vector ENU -> NED: north = y_enu, east = x_enu, down = -z_enu (works on (..., 3))."""
    if type(v) is list and len(v) == 3:  # three numbers (a message's fields): no array in between
        return np.array([float(v[1]), float(v[0]), -float(v[2])])
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        return np.array([v[1], v[0], -v[2]])
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """World vector NED -> ENU (the same permutation; it is its own inverse)."""
    return enu_to_ned(v)


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """Body vector FLU -> FRD: a half turn about body x (works on (..., 3))."""
    if type(v) is list and len(v) == 3:  # three numbers (a message's fields): no array in between
        return np.array([float(v[0]), -float(v[1]), -float(v[2])])
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        return np.array([v[0], -v[1], -v[2]])
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def flu_to_frd_floats(x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`flu_to_frd` of three numbers, as floats."""
    return float(x), -float(y), -float(z)


def frd_to_flu_floats(x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`frd_to_flu` of three numbers, as floats."""
    return flu_to_frd_floats(x, y, z)


def frd_to_flu(v: np.ndarray) -> np.ndarray:
    """Body vector FRD -> FLU (its own inverse)."""
    return flu_to_frd(v)


def _swap_frames(q: np.ndarray) -> np.ndarray:
    """q_ENU->NED ⊗ q ⊗ q_FRD->FLU written out: s (w+z, x+y, x-y, w-z) with s = √½, then w >= 0.

    The map is its own inverse (both frame changes are half turns), so it serves both directions.
    """
    return np.array(_swap_frames_floats(*(float(v) for v in q)))


def _swap_frames_floats(w: float, x: float, y: float, z: float) -> list[float]:
    n = math.sqrt(w * w + x * x + y * y + z * z)
    s = _SQRT_HALF / n if w + z >= 0.0 else -_SQRT_HALF / n
    return [s * (w + z), s * (x + y), s * (x - y), s * (w - z)]


def quat_enu_flu_to_ned_frd(q: np.ndarray) -> np.ndarray:
    """Attitude quaternion FLU -> ENU  into  FRD -> NED (MAVLink's), w >= 0.

    Equals ``q_NED_from_ENU ⊗ q ⊗ q_FLU_from_FRD`` (half turns about (1,1,0)/√2 and about body x).
    """
    return _swap_frames(q)


def euler_enu_flu_to_quat_ned_frd(phi: float, theta: float, psi: float) -> list[float]:
    """ZYX Euler angles [rad] of FLU in ENU -> the quaternion [w, x, y, z] of FRD in NED (MAVLink's
    attitude setpoint), as floats: ``quat_enu_flu_to_ned_frd(euler_to_quaternion(...))`` to the bit."""
    return _swap_frames_floats(*euler_to_quaternion_floats(float(phi), float(theta), float(psi)))


def quat_ned_frd_to_enu_flu(q: np.ndarray) -> np.ndarray:
    """Attitude quaternion FRD -> NED (MAVLink's)  into  FLU -> ENU, w >= 0."""
    return _swap_frames(q)


def euler_enu_flu_to_ned_frd(eul: np.ndarray) -> np.ndarray:
    """ZYX Euler angles of FLU in ENU -> ZYX Euler angles of FRD in NED (MAVLink ATTITUDE).

    Exactly ``[phi, -theta, pi/2 - psi]`` (yaw wrapped): T = Rz(π/2) Rx(π) and the body half turn
    Rx(π) commute through the ZYX product as Rx(π) Rz(ψ) = Rz(-ψ) Rx(π), Rx(π) Ry(θ) = Ry(-θ) Rx(π).
    """
    phi, theta, psi = eul
    return np.array([float(phi), -float(theta), float(wrap_pi(np.pi / 2 - psi))])


def euler_ned_frd_to_enu_flu(eul: np.ndarray) -> np.ndarray:
    """ZYX Euler angles of FRD in NED (MAVLink) -> ZYX Euler angles of FLU in ENU (the same map)."""
    return euler_enu_flu_to_ned_frd(eul)


def yaw_enu_to_ned(yaw: float | np.ndarray) -> float | np.ndarray:
    """Heading ENU (from east, counter-clockwise) -> NED (from north, clockwise), wrapped."""
    return wrap_pi(np.pi / 2 - np.asarray(yaw, dtype=float))


def yaw_ned_to_enu(yaw: float | np.ndarray) -> float | np.ndarray:
    """Heading NED -> ENU, wrapped (the same map; it is its own inverse)."""
    return yaw_enu_to_ned(yaw)
