"""Compiled physics kernels: the two plants, RK4 at the physics rate, and the vehicle's 1-kHz rate loop.

Everything here is ENU world / FLU body, SI units, radians, flat float64 arrays (numba ``njit``).
The Python wrappers in :mod:`sitl_sim.plant` own the array layouts; nothing else calls these.

Array layouts
-------------
``prm`` (see :func:`sitl_sim.plant.pack_params`)::

    0 m, 1 g, 2:5 J, 5:8 K_zeta, 8:11 K_vartheta, 11 l, 12 c, 13 kappa, 14 omega_max, 15 omega_min,
    16 motor tau, 17 thrust_max, 18:21 attitude P, 21:24 rate P, 24:27 rate I, 27:30 rate max,
    30 ground plane (0/1), 31 rate-integrator limit, 32:35 torque max, 35 ground height [m]

``cmd``::

    0 mode (0 idle, 1 direct thrust+torque, 2 attitude, 3 body rates), 1 thrust [N],
    2:6 attitude setpoint quaternion (FLU->ENU), 6:9 body-rate setpoint [rad/s, FLU],
    9:12 direct torque [N m] (paper model: u_2 in Euler coordinates; rigid: body FLU)

``dist``: (2n+1, 6) disturbance at the RK4 stage times t0 + k h/2: force [N, ENU], torque [N m].

``aux`` (out): 0:3 world acceleration at the end [m/s²], 3 on ground (0/1), 4 max touchdown speed
[m/s] (kept across calls), 5 collective thrust applied [N].

State: paper ``x = [p(3), v(3), eul(3), deul(3)]``; rigid ``x = [p(3), v(3), q(4), omega(3), w_rotor(4)]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MODE_IDLE = 0
MODE_DIRECT = 1
MODE_ATTITUDE = 2
MODE_RATES = 3

N_PRM = 36
PAPER_NX = 12
RIGID_NX = 17


@njit(cache=True, fastmath=False)
def _rot_euler(phi, theta, psi, R):
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R[0, 0] = cp * ct
    R[0, 1] = sf * st * cp - cf * sp
    R[0, 2] = cf * st * cp + sf * sp
    R[1, 0] = sp * ct
    R[1, 1] = sf * st * sp + cf * cp
    R[1, 2] = cf * st * sp - sf * cp
    R[2, 0] = -st
    R[2, 1] = sf * ct
    R[2, 2] = cf * ct


@njit(cache=True)
def _quat_euler(phi, theta, psi, q):
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    q[0] = cf * ct * cp + sf * st * sp
    q[1] = sf * ct * cp - cf * st * sp
    q[2] = cf * st * cp + sf * ct * sp
    q[3] = cf * ct * sp - sf * st * cp


@njit(cache=True)
def _rot_quat(q0, q1, q2, q3, R):
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    w, x, y, z = q0 / n, q1 / n, q2 / n, q3 / n
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True)
def _rate_loop(q, omega, cmd, integ, prm, h, alpha):
    """PX4-style attitude P -> body-rate PI; writes the angular-acceleration demand alpha [rad/s²]."""
    mode = int(cmd[0])
    rsp = np.empty(3)
    if mode == MODE_ATTITUDE:
        # attitude error in body frame: q_e = conj(q) (x) q_sp
        w0, x0, y0, z0 = q[0], -q[1], -q[2], -q[3]
        w1, x1, y1, z1 = cmd[2], cmd[3], cmd[4], cmd[5]
        ew = w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1
        ex = w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1
        ey = w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1
        ez = w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1
        s = 2.0 if ew >= 0.0 else -2.0
        rsp[0] = prm[18] * s * ex
        rsp[1] = prm[19] * s * ey
        rsp[2] = prm[20] * s * ez
    else:
        rsp[0] = cmd[6]
        rsp[1] = cmd[7]
        rsp[2] = cmd[8]
    lim = prm[31]
    for k in range(3):
        r = min(max(rsp[k], -prm[27 + k]), prm[27 + k])
        err = r - omega[k]
        if abs(err) < 0.3:  # anti-windup: integrate only near the setpoint, not through transients
            integ[k] = min(max(integ[k] + prm[24 + k] * err * h, -lim), lim)
        alpha[k] = prm[21 + k] * err + integ[k]


# ----------------------------------------------------------------------------- paper model
@njit(cache=True)
def paper_deriv(x, F, u2, d, prm, out):
    """SPEC §2 eq. (1): m ζ̈ = -K_ζ ζ̇ + R b_z F - m g b_z + d_ζ;  J ϑ̈ = -K_ϑ ϑ̇ + u_2 + d_ϑ."""
    R = np.empty((3, 3))
    _rot_euler(x[6], x[7], x[8], R)
    m = prm[0]
    for k in range(3):
        out[k] = x[3 + k]
        out[3 + k] = (R[k, 2] * F - prm[5 + k] * x[3 + k] + d[k]) / m
        out[6 + k] = x[9 + k]
        out[9 + k] = (-prm[8 + k] * x[9 + k] + u2[k] + d[3 + k]) / prm[2 + k]
    out[5] -= prm[1]


@njit(cache=True)
def _paper_inputs(x, cmd, integ, prm, h, u2):
    """Collective thrust [N] and u_2 [N m] for the current command (rate loop for modes 2, 3)."""
    mode = int(cmd[0])
    if mode == MODE_IDLE:
        u2[:] = 0.0
        integ[:] = 0.0
        return 0.0
    F = min(max(cmd[1], 0.0), prm[17])
    if mode == MODE_DIRECT:
        for k in range(3):
            u2[k] = cmd[9 + k]
        return F
    phi, theta = x[6], x[7]
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    # body rates omega = W deul
    omega = np.empty(3)
    omega[0] = x[9] - st * x[11]
    omega[1] = cf * x[10] + sf * ct * x[11]
    omega[2] = -sf * x[10] + cf * ct * x[11]
    q = np.empty(4)
    _quat_euler(x[6], x[7], x[8], q)
    alpha = np.empty(3)
    _rate_loop(q, omega, cmd, integ, prm, h, alpha)
    # Euler accelerations for that body acceleration (W^-1 alpha), then u_2 = J ddeul
    ct = ct if abs(ct) > 1e-3 else (1e-3 if ct >= 0 else -1e-3)
    dd0 = alpha[0] + sf * st / ct * alpha[1] + cf * st / ct * alpha[2]
    dd1 = cf * alpha[1] - sf * alpha[2]
    dd2 = sf / ct * alpha[1] + cf / ct * alpha[2]
    u2[0] = min(max(prm[2] * dd0, -prm[32]), prm[32])
    u2[1] = min(max(prm[3] * dd1, -prm[33]), prm[33])
    u2[2] = min(max(prm[4] * dd2, -prm[34]), prm[34])
    return F


@njit(cache=True)
def paper_advance(x, cmd, integ, dist, prm, h, n, aux):
    """Advance the paper plant n RK4 steps of h [s] in place (inner loop at each step)."""
    nx = PAPER_NX
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    xs = np.empty(nx)
    u2 = np.empty(3)
    F = 0.0
    ground = prm[30] > 0.5
    on_ground = aux[3]
    for i in range(n):
        F = _paper_inputs(x, cmd, integ, prm, h, u2)
        paper_deriv(x, F, u2, dist[2 * i], prm, k1)
        for j in range(nx):
            xs[j] = x[j] + 0.5 * h * k1[j]
        paper_deriv(xs, F, u2, dist[2 * i + 1], prm, k2)
        for j in range(nx):
            xs[j] = x[j] + 0.5 * h * k2[j]
        paper_deriv(xs, F, u2, dist[2 * i + 1], prm, k3)
        for j in range(nx):
            xs[j] = x[j] + h * k3[j]
        paper_deriv(xs, F, u2, dist[2 * i + 2], prm, k4)
        for j in range(nx):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        touching = ground and x[2] <= prm[35]
        if touching:
            if x[5] < 0.0 and on_ground < 0.5:  # a touchdown, not resting on the ground
                aux[4] = max(aux[4], -x[5])
            x[2] = prm[35]
            x[3] = x[4] = x[5] = 0.0
            x[6] = x[7] = 0.0
            x[9] = x[10] = x[11] = 0.0
            integ[:] = 0.0
            on_ground = 1.0
        else:
            on_ground = 0.0
    paper_deriv(x, F, u2, dist[2 * n], prm, k1)
    for j in range(3):
        aux[j] = 0.0 if on_ground > 0.5 else k1[3 + j]
    aux[3] = on_ground
    aux[5] = F


# ----------------------------------------------------------------------------- rigid body
@njit(cache=True)
def rigid_deriv(x, wcmd, d, prm, out):
    """Newton-Euler with quaternion attitude, gyroscopic ω×Jω, '+' mixer and first-order motors."""
    kap, l, c = prm[13], prm[11], prm[12]
    f1 = kap * x[13] * x[13]
    f2 = kap * x[14] * x[14]
    f3 = kap * x[15] * x[15]
    f4 = kap * x[16] * x[16]
    F = f1 + f2 + f3 + f4
    tx = l * (f2 - f4)
    ty = l * (f3 - f1)
    tz = c * (f1 - f2 + f3 - f4)
    R = np.empty((3, 3))
    _rot_quat(x[6], x[7], x[8], x[9], R)
    m = prm[0]
    for k in range(3):
        out[k] = x[3 + k]
        out[3 + k] = (R[k, 2] * F - prm[5 + k] * x[3 + k] + d[k]) / m
    out[5] -= prm[1]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    Jx, Jy, Jz = prm[2], prm[3], prm[4]
    # J ω̇ = τ + d - K ω - ω × (J ω)
    out[10] = (tx + d[3] - prm[8] * wx - (wy * Jz * wz - wz * Jy * wy)) / Jx
    out[11] = (ty + d[4] - prm[9] * wy - (wz * Jx * wx - wx * Jz * wz)) / Jy
    out[12] = (tz + d[5] - prm[10] * wz - (wx * Jy * wy - wy * Jx * wx)) / Jz
    tau_m = prm[16]
    for k in range(4):
        out[13 + k] = (wcmd[k] - x[13 + k]) / tau_m


@njit(cache=True)
def mix(F, tx, ty, tz, prm, f):
    """Rotor thrusts [N] for collective F and body torques; when saturated, yaw is reduced first
    (to the largest feasible part), then every rotor is clipped to [f_min, f_max]."""
    l, c = prm[11], prm[12]
    fmax = prm[17] / 4.0
    fmin = prm[13] * prm[15] * prm[15]
    f[0] = 0.25 * F - 0.5 * ty / l
    f[2] = 0.25 * F + 0.5 * ty / l
    f[1] = 0.25 * F + 0.5 * tx / l
    f[3] = 0.25 * F - 0.5 * tx / l
    # yaw adds +d to rotors 1, 3 and -d to rotors 2, 4 (tau_z = 4 c d)
    d = 0.25 * tz / c
    hi = min(fmax - max(f[0], f[2]), min(f[1], f[3]) - fmin)
    lo = max(fmin - min(f[0], f[2]), max(f[1], f[3]) - fmax)
    if lo <= hi:
        d = min(max(d, lo), hi)
    else:
        d = 0.0
    f[0] += d
    f[2] += d
    f[1] -= d
    f[3] -= d
    for k in range(4):
        f[k] = min(max(f[k], fmin), fmax)


@njit(cache=True)
def _rigid_rotor_command(x, cmd, integ, prm, h, wcmd):
    mode = int(cmd[0])
    if mode == MODE_IDLE:
        wcmd[:] = 0.0
        integ[:] = 0.0
        return
    F = min(max(cmd[1], 0.0), prm[17])
    if mode == MODE_DIRECT:
        tx, ty, tz = cmd[9], cmd[10], cmd[11]
    else:
        alpha = np.empty(3)
        q = np.empty(4)
        n = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        for k in range(4):
            q[k] = x[6 + k] / n
        _rate_loop(q, x[10:13], cmd, integ, prm, h, alpha)
        Jx, Jy, Jz = prm[2], prm[3], prm[4]
        wx, wy, wz = x[10], x[11], x[12]
        tx = Jx * alpha[0] + (wy * Jz * wz - wz * Jy * wy)
        ty = Jy * alpha[1] + (wz * Jx * wx - wx * Jz * wz)
        tz = Jz * alpha[2] + (wx * Jy * wy - wy * Jx * wx)
    f = np.empty(4)
    mix(F, tx, ty, tz, prm, f)
    for k in range(4):
        wcmd[k] = min(max(math.sqrt(f[k] / prm[13]), prm[15]), prm[14])


@njit(cache=True)
def rigid_advance(x, cmd, integ, dist, prm, h, n, aux):
    """Advance the rigid-body plant n RK4 steps of h [s] in place (rate loop and mixer at each step)."""
    nx = RIGID_NX
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    xs = np.empty(nx)
    wcmd = np.empty(4)
    ground = prm[30] > 0.5
    on_ground = aux[3]
    for i in range(n):
        _rigid_rotor_command(x, cmd, integ, prm, h, wcmd)
        rigid_deriv(x, wcmd, dist[2 * i], prm, k1)
        for j in range(nx):
            xs[j] = x[j] + 0.5 * h * k1[j]
        rigid_deriv(xs, wcmd, dist[2 * i + 1], prm, k2)
        for j in range(nx):
            xs[j] = x[j] + 0.5 * h * k2[j]
        rigid_deriv(xs, wcmd, dist[2 * i + 1], prm, k3)
        for j in range(nx):
            xs[j] = x[j] + h * k3[j]
        rigid_deriv(xs, wcmd, dist[2 * i + 2], prm, k4)
        for j in range(nx):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        qn = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        for j in range(4):
            x[6 + j] /= qn
        touching = ground and x[2] <= prm[35]
        if touching:
            if x[5] < 0.0 and on_ground < 0.5:  # a touchdown, not resting on the ground
                aux[4] = max(aux[4], -x[5])
            x[2] = prm[35]
            x[3] = x[4] = x[5] = 0.0
            # rest flat on the ground, keeping the heading
            yaw = math.atan2(2 * (x[6] * x[9] + x[7] * x[8]), 1 - 2 * (x[8] ** 2 + x[9] ** 2))
            x[6] = math.cos(yaw / 2)
            x[7] = 0.0
            x[8] = 0.0
            x[9] = math.sin(yaw / 2)
            x[10] = x[11] = x[12] = 0.0
            integ[:] = 0.0
            on_ground = 1.0
        else:
            on_ground = 0.0
    rigid_deriv(x, wcmd, dist[2 * n], prm, k1)
    kap = prm[13]
    F = 0.0
    for k in range(4):
        F += kap * x[13 + k] ** 2
    for j in range(3):
        aux[j] = 0.0 if on_ground > 0.5 else k1[3 + j]
    aux[3] = on_ground
    aux[5] = F


# ----------------------------------------------------------------------------- telemetry
@njit(cache=True)
def ned_telemetry(q, omega, p, v, acc, g, out):
    """The MAVLink telemetry fields of an ENU/FLU truth, in NED/FRD (the hot path of every step).

    Same conventions as :mod:`controller.frames` (tested against it and against independent
    formulas): out = [roll, pitch, yaw, p, q, r (FRD), qw, qx, qy, qz (FRD->NED), north, east,
    down, vn, ve, vd, fx, fy, fz (specific force, FRD)].
    """
    s = math.sqrt(0.5)
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    w0, x0, y0, z0 = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    # q_ned = q(ENU->NED) (x) q (x) q(FRD->FLU), with w >= 0
    w = s * (w0 + z0)
    x = s * (x0 + y0)
    y = s * (x0 - y0)
    z = s * (w0 - z0)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    out[0] = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    out[1] = math.asin(min(1.0, max(-1.0, 2 * (w * y - z * x))))
    out[2] = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    out[3] = omega[0]
    out[4] = -omega[1]
    out[5] = -omega[2]
    out[6], out[7], out[8], out[9] = w, x, y, z
    out[10], out[11], out[12] = p[1], p[0], -p[2]
    out[13], out[14], out[15] = v[1], v[0], -v[2]
    R = np.empty((3, 3))
    _rot_quat(w0, x0, y0, z0, R)
    a0, a1, a2 = acc[0], acc[1], acc[2] + g
    fx = R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2
    fy = R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2
    fz = R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2
    out[16], out[17], out[18] = fx, -fy, -fz


def warm_up() -> None:
    """Compile (or load from the cache) every kernel now, so the first control period of a flight
    never stalls for seconds while numba compiles."""
    prm = np.zeros(N_PRM)
    prm[0], prm[1], prm[2:5], prm[13], prm[14], prm[16], prm[17] = 1.0, 9.8, 0.1, 1e-5, 900.0, 0.02, 40.0
    prm[11], prm[12], prm[32:35] = 0.4, 0.05, 1.0
    cmd = np.zeros(12)
    cmd[0], cmd[1], cmd[2] = MODE_ATTITUDE, 9.8, 1.0
    dist = np.zeros((3, 6))
    integ, aux = np.zeros(3), np.zeros(6)
    paper_advance(np.zeros(PAPER_NX), cmd, integ, dist, prm, 1e-3, 1, aux)
    xr = np.zeros(RIGID_NX)
    xr[6] = 1.0
    rigid_advance(xr, cmd, integ, dist, prm, 1e-3, 1, aux)
    ned_telemetry(np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 9.8, np.zeros(19))
