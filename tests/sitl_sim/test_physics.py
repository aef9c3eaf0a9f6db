"""Closed-form checks of both plants (SPEC §2), the mixer, the ground plane and the disturbances (SPEC §3).

Every expected value is computed here from physics (free fall, linear first-order responses,
conservation laws, SPEC §2 eq. (1) transcribed in numpy), never copied from a run of the code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from sitl_sim import kernels
from sitl_sim.disturbance import (
    DisturbanceFileError,
    NoDisturbance,
    PaperDisturbance,
    ProfileDisturbance,
    paper_windows,
)
from sitl_sim.plant import (
    ActuatorCommand,
    ActuatorMode,
    InitialState,
    PaperPlant,
    RigidBodyPlant,
    pack_params,
)
from sitl_sim.scenario import make_scenario
from sitl_sim.vehicle import load_vehicle

PLANTS = [PaperPlant, RigidBodyPlant]
IDLE = ActuatorCommand(ActuatorMode.IDLE)


# ----------------------------------------------------------------------------- helpers
@dataclass
class ConstantDisturbance:
    """d = const: [force (N, ENU), torque (N m)]."""

    value: np.ndarray

    def sample(self, t: np.ndarray) -> np.ndarray:
        return np.tile(np.asarray(self.value, dtype=float), (len(t), 1))


@dataclass
class SmoothDisturbance:
    """A smooth, nontrivial disturbance for the convergence test."""

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.stack(
            [
                0.5 * np.sin(2.0 * t),
                0.3 * np.cos(3.0 * t),
                0.2 * np.sin(t),
                0.5 * np.sin(80.0 * t),  # fast torques: the paper model's attitude is linear,
                -0.4 * np.cos(60.0 * t),  # so its RK4 error comes from the forcing alone
                0.3 * np.sin(50.0 * t),
            ],
            axis=-1,
        )


def base_vehicle():
    return load_vehicle()


def dragless(vehicle=None, **body):
    vehicle = vehicle or base_vehicle()
    b = replace(vehicle.body, drag_translational=(0.0, 0.0, 0.0), drag_rotational=(0.0, 0.0, 0.0), **body)
    return replace(vehicle, body=b)


def fly(plant, seconds, command, disturbance=None, dt=0.01, t_scenario=0.0, every=None):
    """Advance ``seconds`` in steps of dt; returns t_scenario at the end (and calls every(plant, t))."""
    disturbance = disturbance if disturbance is not None else NoDisturbance()
    n = int(round(seconds / dt))
    t = t_scenario
    for _ in range(n):
        plant.advance(dt, command, disturbance, t)
        t += dt
        if every is not None:
            every(plant, t - t_scenario)
    return t


def hover_rotor_speed(vehicle):
    return math.sqrt(vehicle.body.mass * vehicle.body.gravity / 4.0 / vehicle.rotors.thrust_coefficient)


def spec_R(phi, theta, psi):
    """SPEC §2's printed R(vartheta)."""
    cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi))
    return np.array(
        [
            [cp * ct, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [sp * ct, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def quat_to_R(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ----------------------------------------------------------------------------- free fall
@pytest.mark.parametrize("cls", PLANTS)
def test_free_fall_closed_form(cls):
    vehicle = dragless()
    g = vehicle.body.gravity
    z0, vx0, vy0 = 50.0, 1.5, -0.5
    plant = cls(vehicle, ground=False)
    plant.reset(InitialState(position=(1.0, 2.0, z0), velocity=(vx0, vy0, 0.0), euler=(0.2, -0.1, 0.7)))
    checks = []

    def check(p, t):
        s = p.state()
        exp_p = np.array([1.0 + vx0 * t, 2.0 + vy0 * t, z0 - 0.5 * g * t * t])
        exp_v = np.array([vx0, vy0, -g * t])
        assert np.allclose(s.position, exp_p, rtol=1e-12, atol=1e-9), (t, s.position, exp_p)
        assert np.allclose(s.velocity, exp_v, rtol=1e-12, atol=1e-9), (t, s.velocity, exp_v)
        assert np.allclose(s.acceleration, [0.0, 0.0, -g], atol=1e-12)
        assert s.thrust == 0.0 and not s.on_ground
        checks.append(t)

    fly(plant, 3.0, IDLE, dt=0.25, every=check)
    assert len(checks) == 12
    assert plant.t == pytest.approx(3.0)
    # the drop itself: 0.5 g t^2 = 44.1 m with g = 9.8
    assert plant.state().position[2] == pytest.approx(z0 - 0.5 * 9.8 * 9.0, rel=1e-12)


# ----------------------------------------------------------------------------- hover
def test_paper_hover_equilibrium():
    vehicle = base_vehicle()  # drag on: irrelevant at rest
    mg = vehicle.body.mass * vehicle.body.gravity
    plant = PaperPlant(vehicle, ground=False)
    plant.reset(InitialState(position=(3.0, -2.0, 8.0), euler=(0.0, 0.0, 0.9)))
    cmd = ActuatorCommand(ActuatorMode.DIRECT, thrust=mg)
    fly(plant, 5.0, cmd, dt=0.1)
    s = plant.state()
    assert np.max(np.abs(s.position - [3.0, -2.0, 8.0])) < 1e-9
    assert np.max(np.abs(s.velocity)) < 1e-9
    assert np.allclose(s.euler, [0.0, 0.0, 0.9], atol=1e-12)
    assert s.thrust == pytest.approx(mg)


def test_paper_thrust_imbalance_accelerates_vertically():
    """Guard that the hover test can fail: 1 % extra thrust climbs by 0.5 (0.01 g) t^2."""
    vehicle = dragless()
    mg = vehicle.body.mass * vehicle.body.gravity
    plant = PaperPlant(vehicle)
    plant.reset(InitialState(position=(0.0, 0.0, 8.0)))
    fly(plant, 2.0, ActuatorCommand(ActuatorMode.DIRECT, thrust=1.01 * mg), dt=0.1)
    assert plant.state().position[2] == pytest.approx(8.0 + 0.5 * 0.01 * vehicle.body.gravity * 4.0, rel=1e-9)


def test_rigid_hover_equilibrium():
    vehicle = base_vehicle()
    mg = vehicle.body.mass * vehicle.body.gravity
    plant = RigidBodyPlant(vehicle, ground=False)
    p0 = np.array([-1.0, 4.0, 8.0])
    plant.reset(InitialState(position=tuple(p0), euler=(0.0, 0.0, -2.0)))
    w_h = hover_rotor_speed(vehicle)
    plant.set_rotor_speeds(np.full(4, w_h))
    s = plant.state()
    assert s.rotor_speeds == pytest.approx(np.full(4, w_h))
    fly(plant, 5.0, ActuatorCommand(ActuatorMode.DIRECT, thrust=mg), dt=0.1)
    s = plant.state()
    assert np.max(np.abs(s.position - p0)) < 1e-6
    assert np.max(np.abs(s.velocity)) < 1e-6
    assert np.max(np.abs(s.body_rates)) < 1e-9
    assert np.allclose(s.euler, [0.0, 0.0, -2.0], atol=1e-9)
    assert np.allclose(s.rotor_speeds, w_h, rtol=1e-9)
    assert s.thrust == pytest.approx(mg, rel=1e-9)


# ----------------------------------------------------------------------------- constant torque
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_paper_constant_torque_first_order_rate_response(axis):
    """J phi'' = -K phi' + u from rest: phi' = u/K (1 - e^{-t/tau}), phi = u/K (t - tau (1 - e^{-t/tau}))."""
    vehicle = base_vehicle()
    J = vehicle.body.inertia[axis]
    K = vehicle.body.drag_rotational[axis]
    assert K > 0
    tau = J / K
    u = 0.05
    torque = np.zeros(3)
    torque[axis] = u
    plant = PaperPlant(vehicle)
    plant.reset(InitialState(position=(0.0, 0.0, 100.0)))
    cmd = ActuatorCommand(ActuatorMode.DIRECT, thrust=0.0, torque=torque)
    others = [k for k in range(3) if k != axis]

    def check(p, t):
        s = p.state()
        rate = u / K * (1.0 - math.exp(-t / tau))
        angle = u / K * (t - tau * (1.0 - math.exp(-t / tau)))
        assert s.euler_rates[axis] == pytest.approx(rate, rel=1e-9, abs=1e-12)
        assert s.euler[axis] == pytest.approx(angle, rel=1e-9, abs=1e-12)
        assert np.all(s.euler[others] == 0.0) and np.all(s.euler_rates[others] == 0.0)

    fly(plant, 2.0, cmd, dt=0.05, every=check)
    # the drag is visible: the rate is below the drag-free u t / J by a measurable amount
    s = plant.state()
    assert s.euler_rates[axis] < 0.99 * u * 2.0 / J


@pytest.mark.parametrize("source", ["rotors", "disturbance"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rigid_constant_body_torque_without_drag(axis, source):
    """With zero rotational drag, omega_axis = tau t / J_axis and the other body rates stay zero.

    'rotors': the torque is produced by the four rotors (mixer, kappa omega^2, arm geometry), preset to
    the speeds that make it (computed here from VehicleParams.mixer) so no motor lag is involved.
    'disturbance': the torque enters as d_vartheta (body FLU for the rigid model).
    """
    vehicle = dragless()
    J = vehicle.body.inertia[axis]
    mg = vehicle.body.mass * vehicle.body.gravity
    tau = 0.2 if axis < 2 else 0.05
    torque = np.zeros(3)
    torque[axis] = tau
    plant = RigidBodyPlant(vehicle)
    plant.reset(InitialState(position=(0.0, 0.0, 100.0)))
    if source == "rotors":
        f = np.linalg.solve(vehicle.mixer, np.concatenate([[mg], torque]))
        assert np.all(f > 0) and np.all(f < vehicle.rotor_thrust_max)
        plant.set_rotor_speeds(np.sqrt(f / vehicle.rotors.thrust_coefficient))
        cmd = ActuatorCommand(ActuatorMode.DIRECT, thrust=mg, torque=torque)
        dist = NoDisturbance()
    else:
        cmd = IDLE
        dist = ConstantDisturbance(np.concatenate([np.zeros(3), torque]))
    others = [k for k in range(3) if k != axis]

    def check(p, t):
        w = p.state().body_rates
        assert w[axis] == pytest.approx(tau * t / J, rel=1e-9)
        assert np.max(np.abs(w[others])) < 1e-12

    fly(plant, 2.0, cmd, dist, dt=0.05, every=check)
    # the attitude is a rotation about that body axis by tau t^2 / (2 J)
    angle = tau * 4.0 / (2.0 * J)
    q = plant.state().quaternion
    expected = np.zeros(4)
    expected[0] = math.cos(angle / 2)
    expected[1 + axis] = math.sin(angle / 2)
    assert np.allclose(q, expected, atol=1e-9)


# ----------------------------------------------------------------------------- terminal velocity
def test_paper_drag_limited_velocity_exponential_approach():
    vehicle = base_vehicle()
    m = vehicle.body.mass
    K = vehicle.body.drag_translational[0]
    mg = m * vehicle.body.gravity
    Fd = 0.1
    plant = PaperPlant(vehicle)
    plant.reset(InitialState(position=(0.0, 0.0, 10.0)))
    cmd = ActuatorCommand(ActuatorMode.DIRECT, thrust=mg)
    dist = ConstantDisturbance(np.array([Fd, 0, 0, 0, 0, 0]))

    def check(p, t):
        s = p.state()
        v = Fd / K * (1.0 - math.exp(-K * t / m))
        x = Fd / K * (t - m / K * (1.0 - math.exp(-K * t / m)))
        assert s.velocity[0] == pytest.approx(v, rel=1e-9)
        assert s.position[0] == pytest.approx(x, rel=1e-9)
        assert abs(s.velocity[1]) < 1e-15 and abs(s.position[2] - 10.0) < 1e-9

    fly(plant, 30.0, cmd, dist, dt=1.0, every=check)


def test_paper_terminal_velocity_is_force_over_drag():
    """With a larger K_zeta (tau = m/K = 4.66 s) the vehicle reaches v_x = F_d / K_zeta."""
    v0 = base_vehicle()
    vehicle = replace(v0, body=replace(v0.body, drag_translational=(0.5, 0.25, 0.01)))
    mg = vehicle.body.mass * vehicle.body.gravity
    F = np.array([0.3, -0.2, 0.0])
    plant = PaperPlant(vehicle)
    plant.reset(InitialState(position=(0.0, 0.0, 10.0)))
    fly(plant, 100.0, ActuatorCommand(ActuatorMode.DIRECT, thrust=mg), ConstantDisturbance(np.r_[F, 0, 0, 0]), dt=1.0)
    s = plant.state()
    assert s.velocity[0] == pytest.approx(F[0] / 0.5, rel=1e-6)
    assert s.velocity[1] == pytest.approx(F[1] / 0.25, rel=1e-4)  # tau = 9.3 s: e^-10.7
    assert np.allclose(s.acceleration[:2], 0.0, atol=1e-5)


# ----------------------------------------------------------------------------- conservation laws
@pytest.mark.parametrize("inertia", [(0.16, 0.16, 0.32), (0.10, 0.16, 0.32)])
def test_rigid_torque_free_spin_conserves_energy_and_momentum(inertia):
    from controller import frames

    vehicle = dragless(inertia=inertia)
    J = np.array(inertia)
    eul0 = np.array([0.3, -0.2, 0.4])
    w0 = np.array([1.0, -0.7, 1.5])  # not along a principal axis
    plant = RigidBodyPlant(vehicle)
    plant.reset(
        InitialState(position=(0.0, 0.0, 1000.0), euler=tuple(eul0),
                     euler_rates=tuple(frames.euler_rates_from_body_rates(eul0, w0)))
    )
    s = plant.state()
    assert np.allclose(s.body_rates, w0, atol=1e-12)
    E0 = 0.5 * w0 @ (J * w0)
    L0 = quat_to_R(s.quaternion) @ (J * w0)
    drift = {"E": 0.0, "L": 0.0, "dw": 0.0}

    def check(p, t):
        st = p.state()
        w = st.body_rates
        E = 0.5 * w @ (J * w)
        L = quat_to_R(st.quaternion) @ (J * w)
        drift["E"] = max(drift["E"], abs(E - E0) / E0)
        drift["L"] = max(drift["L"], np.linalg.norm(L - L0) / np.linalg.norm(L0))
        drift["dw"] = max(drift["dw"], np.linalg.norm(w - w0))

    fly(plant, 10.0, IDLE, dt=0.1, every=check)
    assert drift["E"] < 1e-8, drift
    assert drift["L"] < 1e-8, drift
    # the body rates really precess (so the gyroscopic term is exercised)
    assert drift["dw"] > 0.1, drift


@pytest.mark.parametrize("cls", PLANTS)
def test_translational_energy_conserved_without_drag(cls):
    vehicle = dragless()
    m, g = vehicle.body.mass, vehicle.body.gravity
    plant = cls(vehicle)
    plant.reset(InitialState(position=(0.0, 0.0, 20.0), velocity=(3.0, -1.0, 12.0), euler=(0.5, 0.2, 0.1),
                             euler_rates=(0.3, -0.4, 0.2)))

    def energy(s):
        return 0.5 * m * s.velocity @ s.velocity + m * g * s.position[2]

    E0 = energy(plant.state())
    worst = [0.0]

    def check(p, t):
        worst[0] = max(worst[0], abs(energy(p.state()) - E0) / E0)

    fly(plant, 4.0, IDLE, dt=0.1, every=check)
    assert worst[0] < 1e-12


# ----------------------------------------------------------------------------- paper eq. (1) directly
def test_paper_deriv_matches_spec_equation():
    rng = np.random.default_rng(12345)
    for trial in range(40):
        v0 = base_vehicle()
        body = replace(
            v0.body,
            mass=float(rng.uniform(0.5, 5.0)),
            gravity=float(rng.uniform(9.0, 10.0)),
            inertia=tuple(rng.uniform(0.05, 0.5, 3)),
            drag_translational=tuple(rng.uniform(0.0, 0.5, 3)),
            drag_rotational=tuple(rng.uniform(0.0, 0.5, 3)),
        )
        vehicle = replace(v0, body=body)
        prm = pack_params(vehicle, ground=False)
        x = np.concatenate([rng.uniform(-10, 10, 3), rng.uniform(-5, 5, 3),
                            rng.uniform(-1.4, 1.4, 2), rng.uniform(-3, 3, 1), rng.uniform(-4, 4, 3)])
        F = float(rng.uniform(0, 40))
        u2 = rng.uniform(-2, 2, 3)
        d = rng.uniform(-1, 1, 6)
        out = np.empty(12)
        kernels.paper_deriv(x, F, u2, d, prm, out)

        # SPEC §2 eq. (1)
        m, g = body.mass, body.gravity
        Kz, Kt, J = np.diag(body.drag_translational), np.diag(body.drag_rotational), np.diag(body.inertia)
        bz = np.array([0.0, 0.0, 1.0])
        zeta_dot, th, th_dot = x[3:6], x[6:9], x[9:12]
        zeta_ddot = np.linalg.solve(m * np.eye(3), -Kz @ zeta_dot + spec_R(*th) @ bz * F - m * g * bz + d[:3])
        th_ddot = np.linalg.solve(J, -Kt @ th_dot + u2 + d[3:])
        expected = np.concatenate([zeta_dot, zeta_ddot, th_dot, th_ddot])
        assert np.allclose(out, expected, rtol=1e-12, atol=1e-12), (trial, out - expected)


def test_paper_direct_torque_is_u2_in_euler_coordinates():
    """DIRECT torque enters the paper model unchanged as u_2 (SPEC: u_2 = Lambda tau is the input)."""
    vehicle = dragless()
    plant = PaperPlant(vehicle)
    plant.reset(InitialState(position=(0, 0, 50), euler=(0.4, 0.3, 0.2)))
    u = np.array([0.1, -0.05, 0.02])
    fly(plant, 1.0, ActuatorCommand(ActuatorMode.DIRECT, thrust=0.0, torque=u), dt=0.1)
    J = np.array(vehicle.body.inertia)
    assert np.allclose(plant.state().euler_rates, u / J * 1.0, rtol=1e-12)
    assert np.allclose(plant.state().euler, np.array([0.4, 0.3, 0.2]) + 0.5 * u / J, rtol=1e-12)


# ----------------------------------------------------------------------------- RK4 order
def _trajectory(cls, rate_hz, seconds=1.0):
    vehicle = base_vehicle()
    mg = vehicle.body.mass * vehicle.body.gravity
    plant = cls(vehicle, physics_rate_hz=rate_hz)
    plant.reset(InitialState(position=(0.0, 0.0, 10.0), velocity=(1.0, -0.5, 0.3), euler=(0.3, -0.2, 0.5),
                             euler_rates=(15.0, -10.0, 20.0)))  # fast spin: truncation error >> round-off
    dist = SmoothDisturbance()
    dt = 0.01
    for k in range(int(round(seconds / dt))):
        # piecewise constant over each control period: breakpoints are shared by every physics rate
        cmd = ActuatorCommand(
            ActuatorMode.DIRECT,
            thrust=mg * (1.0 + 0.2 * math.sin(0.05 * k)),
            torque=np.array([0.3 * math.sin(0.1 * k), 0.2 * math.cos(0.07 * k), -0.1]),
        )
        plant.advance(dt, cmd, dist, k * dt)
    return plant.x.copy()


@pytest.mark.parametrize("cls", PLANTS)
def test_rk4_fourth_order_convergence(cls):
    ref = _trajectory(cls, 16000.0)
    runs = {r: _trajectory(cls, r) for r in (1000.0, 2000.0, 4000.0)}
    # each group of states separately (the rigid body's rotor speeds would otherwise dominate)
    groups = {"position/velocity": slice(0, 6), "attitude/rates": slice(6, 12 if cls is PaperPlant else 13)}
    if cls is RigidBodyPlant:
        groups["rotor speeds"] = slice(13, 17)
    for name, sl in groups.items():
        err = {r: np.max(np.abs(x[sl] - ref[sl])) for r, x in runs.items()}
        # well above round-off, so the ratios mean something
        assert err[4000.0] > 1e-13, (name, err)
        r1 = err[1000.0] / err[2000.0]
        r2 = err[2000.0] / err[4000.0]
        assert r1 > 8.0 and r2 > 8.0, (name, err, r1, r2)
        assert r1 < 24.0 and r2 < 24.0, (name, err, r1, r2)  # not accidentally cancelling


def test_physics_rate_must_divide_control_period_and_be_at_least_1khz():
    with pytest.raises(ValueError):
        PaperPlant(base_vehicle(), physics_rate_hz=500.0)
    plant = PaperPlant(base_vehicle(), physics_rate_hz=1000.0)
    with pytest.raises(ValueError):
        plant.advance(0.0105, IDLE, NoDisturbance(), 0.0)


# ----------------------------------------------------------------------------- mixer
def test_mixer_inverts_vehicle_mixer_when_not_saturated():
    vehicle = base_vehicle()
    prm = pack_params(vehicle, ground=False)
    fmax = vehicle.rotor_thrust_max
    rng = np.random.default_rng(7)
    M = vehicle.mixer
    n_ok = 0
    for _ in range(400):
        F = rng.uniform(0.2, 0.8) * vehicle.thrust_max
        tq = rng.uniform(-1, 1, 3) * np.array([2.0, 2.0, 0.4])
        f_exact = np.linalg.solve(M, np.concatenate([[F], tq]))
        if np.any(f_exact < 0.0) or np.any(f_exact > fmax):
            continue
        n_ok += 1
        f = np.empty(4)
        kernels.mix(F, tq[0], tq[1], tq[2], prm, f)
        assert np.allclose(M @ f, np.concatenate([[F], tq]), rtol=1e-12, atol=1e-12)
        assert np.allclose(f, f_exact, atol=1e-12)
    assert n_ok > 100


def test_mixer_saturation_keeps_thrusts_in_range_and_gives_up_yaw_first():
    vehicle = base_vehicle()
    prm = pack_params(vehicle, ground=False)
    fmax = vehicle.rotor_thrust_max
    l, c = vehicle.rotors.arm_length, vehicle.rotors.yaw_coefficient
    M = vehicle.mixer
    rng = np.random.default_rng(8)
    n_sat = n_yaw_reduced = 0
    for _ in range(2000):
        F = rng.uniform(0.0, 1.2) * vehicle.thrust_max
        tq = rng.uniform(-1, 1, 3) * np.array([4 * l * fmax, 4 * l * fmax, 4 * c * fmax])
        f = np.empty(4)
        kernels.mix(F, tq[0], tq[1], tq[2], prm, f)
        assert np.all(f >= 0.0) and np.all(f <= fmax * (1 + 1e-12)), (F, tq, f)
        f_exact = np.linalg.solve(M, np.concatenate([[F], tq]))
        feasible = np.all(f_exact >= 0) and np.all(f_exact <= fmax)
        if feasible:
            assert np.allclose(M @ f, np.concatenate([[F], tq]), atol=1e-9)
            continue
        n_sat += 1
        f_noyaw = np.linalg.solve(M, np.array([F, tq[0], tq[1], 0.0]))
        if np.all(f_noyaw >= 0) and np.all(f_noyaw <= fmax):
            # yaw is given up first: collective, roll and pitch torque are kept exactly, and the yaw
            # torque actually produced has the commanded sign and at most its size ...
            n_yaw_reduced += 1
            out = M @ f
            assert np.allclose(out[:3], [F, tq[0], tq[1]], atol=1e-9), (F, tq, f)
            assert 0.0 <= out[3] / tq[2] <= 1.0 + 1e-12, (F, tq, f, out)
            # ... and is no smaller than it must be: some rotor sits at a limit
            assert np.min(f) < 1e-9 or np.max(f) > fmax * (1 - 1e-12), (F, tq, f)
    assert n_sat > 200 and n_yaw_reduced > 20, (n_sat, n_yaw_reduced)


def test_mixer_respects_omega_min():
    v0 = base_vehicle()
    vehicle = replace(v0, rotors=replace(v0.rotors, omega_min=200.0))
    prm = pack_params(vehicle, ground=False)
    fmin = vehicle.rotors.thrust_coefficient * 200.0**2
    f = np.empty(4)
    kernels.mix(0.0, 0.0, 0.0, 0.0, prm, f)
    assert np.allclose(f, fmin)


# ----------------------------------------------------------------------------- ground plane
@pytest.mark.parametrize("cls", PLANTS)
def test_hover_scenario_rests_on_ground_when_idle(cls):
    vehicle = base_vehicle()
    scn = make_scenario("hover", vehicle)
    assert scn.ground is True
    plant = cls(vehicle, ground=scn.ground)
    plant.reset(scn.initial)
    assert plant.state().on_ground
    fly(plant, 2.0, IDLE, scn.disturbance, dt=0.01)
    s = plant.state()
    assert s.on_ground
    assert np.all(s.position == 0.0)
    assert np.all(s.velocity == 0.0)
    assert np.all(s.acceleration == 0.0)
    # an accelerometer on the ground reads +g along body z
    assert np.allclose(s.specific_force(vehicle.body.gravity), [0.0, 0.0, vehicle.body.gravity])


@pytest.mark.parametrize("cls", PLANTS)
def test_resting_on_the_ground_is_not_a_touchdown(cls):
    plant = cls(dragless(), ground=True)
    plant.reset(InitialState())
    fly(plant, 1.0, IDLE, dt=0.01)
    assert plant.state().on_ground and plant.touchdown_speed_max == 0.0


@pytest.mark.parametrize("cls", PLANTS)
def test_drop_from_one_metre_lands_at_free_fall_speed(cls):
    vehicle = dragless()
    g = vehicle.body.gravity
    h = 1.0
    plant = cls(vehicle, ground=True)
    plant.reset(InitialState(position=(0.5, -0.5, h)))
    assert not plant.state().on_ground
    fly(plant, 0.3, IDLE, dt=0.01)
    s = plant.state()
    assert not s.on_ground and s.position[2] == pytest.approx(h - 0.5 * g * 0.09, rel=1e-9)
    assert plant.touchdown_speed_max == 0.0
    fly(plant, 0.7, IDLE, dt=0.01)
    s = plant.state()
    assert s.on_ground and s.position[2] == 0.0 and np.all(s.velocity == 0.0)
    assert np.allclose(s.position[:2], [0.5, -0.5])
    assert plant.touchdown_speed_max == pytest.approx(math.sqrt(2 * g * h), rel=0.02)


def test_rigid_takes_off_from_ground_with_excess_thrust():
    vehicle = base_vehicle()
    mg = vehicle.body.mass * vehicle.body.gravity
    plant = RigidBodyPlant(vehicle, ground=True)
    plant.reset(InitialState())
    plant.set_rotor_speeds(np.full(4, hover_rotor_speed(vehicle) * math.sqrt(1.2)))
    fly(plant, 1.0, ActuatorCommand(ActuatorMode.DIRECT, thrust=1.2 * mg), dt=0.01)
    s = plant.state()
    assert not s.on_ground
    # 0.2 g up, minus a little drag
    assert s.position[2] == pytest.approx(0.5 * 0.2 * vehicle.body.gravity, rel=0.01)


# ----------------------------------------------------------------------------- paper disturbance
def test_paper_windows_match_spec():
    T = 150.0
    w = paper_windows(T)
    assert len(w) == 4
    assert np.allclose(w, [(18.75, 25.0), (37.5, 50.0), (75.0, 90.0), (125.0, 131.25)], rtol=0, atol=1e-12)
    assert np.allclose(PaperDisturbance().windows, w, rtol=0, atol=0)
    assert np.allclose(PaperDisturbance(t_sim=60.0).windows, [(7.5, 10.0), (15.0, 20.0), (30.0, 36.0), (50.0, 52.5)])


def _a(t):
    return np.array([0.2 * math.sin(0.1 * t), 0.2 * math.cos(0.1 * t), 0.1])


def test_paper_disturbance_values_inside_and_outside():
    d = PaperDisturbance(150.0)
    inside, outside = [], [0.0, 5.0, 18.7, 30.0, 60.0, 100.0, 132.0, 149.9, 150.0, -1.0]
    for a, b in [(18.75, 25.0), (37.5, 50.0), (75.0, 90.0), (125.0, 131.25)]:
        inside += [a, a + 1e-9, 0.5 * (a + b), b - 1e-9, b]
        outside += [a - 1e-6, b + 1e-6]
    t = np.array(inside + outside)
    out = d.sample(t)
    assert out.shape == (len(t), 6)
    for i, ti in enumerate(inside):
        assert np.allclose(out[i, :3], _a(ti), atol=1e-15), ti
        assert np.allclose(out[i, 3:], _a(ti), atol=1e-15), ti  # d_zeta = d_vartheta = a(t)
    assert np.all(out[len(inside):] == 0.0)


def test_paper_disturbance_reaches_the_plant_on_the_scenario_clock():
    """Inside a window, drag off, level hover thrust: v(t) = integral of a(t)/m, Euler rates = integral a/J."""
    vehicle = dragless()
    m = vehicle.body.mass
    J = np.array(vehicle.body.inertia)
    mg = m * vehicle.body.gravity
    plant = PaperPlant(vehicle)
    plant.reset(InitialState(position=(0.0, 0.0, 10.0)))
    t0, t1 = 76.0, 80.0  # inside [75, 90]
    fly(plant, t1 - t0, ActuatorCommand(ActuatorMode.DIRECT, thrust=mg), PaperDisturbance(150.0), dt=0.01, t_scenario=t0)
    int_a = np.array([
        0.2 * (-math.cos(0.1 * t1) + math.cos(0.1 * t0)) / 0.1,
        0.2 * (math.sin(0.1 * t1) - math.sin(0.1 * t0)) / 0.1,
        0.1 * (t1 - t0),
    ])
    s = plant.state()
    # translation and attitude are coupled through R(vartheta), so only the rates are closed-form
    assert np.allclose(s.euler_rates, int_a / J, rtol=1e-9)
    # outside the windows nothing happens
    plant.reset(InitialState(position=(0.0, 0.0, 10.0)))
    fly(plant, 4.0, ActuatorCommand(ActuatorMode.DIRECT, thrust=mg), PaperDisturbance(150.0), dt=0.01, t_scenario=60.0)
    assert np.all(plant.state().euler_rates == 0.0) and np.all(plant.state().velocity == 0.0)


# ----------------------------------------------------------------------------- profile disturbance
def _write(tmp_path, text, name="d.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_profile_from_csv_interpolates(tmp_path):
    p = _write(
        tmp_path,
        "# a wind gust\n t , fx, mz ,wy\n\n0, 0, 0, 0\n2, 4, -2, 10\n4, 4, 0, 0\n",
    )
    drag = (0.01, 0.02, 0.03)
    d = ProfileDisturbance.from_csv(p, drag=drag)
    out = d.sample(np.array([-0.5, 0.0, 1.0, 2.0, 3.0, 4.0, 4.5]))
    assert out.shape == (7, 6)
    assert np.allclose(out[:, 0], [0, 0, 2, 4, 4, 4, 0])  # fx, zero outside the span
    assert np.allclose(out[:, 1], [0, 0, 0.02 * 5, 0.02 * 10, 0.02 * 5, 0, 0])  # K_y * wy
    assert np.allclose(out[:, 5], [0, 0, -1, -2, -1, 0, 0])  # mz
    assert np.all(out[:, [2, 3, 4]] == 0.0)


def test_profile_from_csv_adds_force_and_wind(tmp_path):
    p = _write(tmp_path, "t,fx,wx\n0,1,2\n1,1,2\n")
    d = ProfileDisturbance.from_csv(p, drag=(0.5, 0.0, 0.0))
    assert d.sample(np.array([0.5]))[0, 0] == pytest.approx(1.0 + 0.5 * 2.0)


@pytest.mark.parametrize(
    "text",
    [
        "t,fx\n0,1\n0,2\n",  # t not strictly increasing (repeat)
        "t,fx\n0,1\n2,2\n1,3\n",  # t decreasing
        "time,fx\n0,1\n1,2\n",  # no t column
        "fx,fy\n0,1\n1,2\n",  # no t column
        "t,fx\n0,abc\n1,2\n",  # non-numeric value
        "t,fx\nzero,1\n1,2\n",  # non-numeric time
        "t,fx\n0,nan\n1,2\n",  # NaN
        "t,fx,gust\n0,1,1\n1,2,2\n",  # unknown column
        "t,fx\n0,1\n",  # a single row
        "",  # empty file
    ],
)
def test_profile_from_csv_rejects_malformed(tmp_path, text):
    p = _write(tmp_path, text)
    with pytest.raises(DisturbanceFileError) as exc:
        ProfileDisturbance.from_csv(p)
    assert str(p) in str(exc.value)


def test_profile_from_csv_missing_file(tmp_path):
    with pytest.raises(DisturbanceFileError, match="nope.csv"):
        ProfileDisturbance.from_csv(tmp_path / "nope.csv")


def test_profile_from_csv_rejects_short_row(tmp_path):
    p = _write(tmp_path, "t,fx,fy\n0,1,2\n1,3\n2,4,5\n")
    with pytest.raises(DisturbanceFileError):
        ProfileDisturbance.from_csv(p)


def test_scenario_disturbance_file_replaces_disturbance(tmp_path):
    p = _write(tmp_path, "t,fz\n0,1\n10,1\n")
    scn = make_scenario("paper", base_vehicle(), disturbance_file=p)
    assert isinstance(scn.disturbance, ProfileDisturbance)
    assert scn.disturbance.sample(np.array([5.0]))[0, 2] == pytest.approx(1.0)
    paper = make_scenario("paper", base_vehicle())
    assert paper.initial.position == (2.5, 2.5, 0.0) and paper.initial.euler == (1.0, 1.0, 1.0)
    assert paper.ground is False and paper.t_sim == 150.0
