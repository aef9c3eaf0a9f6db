"""Plant models: the paper's (SPEC §2, ideal actuators) and a rigid body with rotors and motors.

Both integrate with RK4 at the physics rate (default 1 kHz) inside compiled kernels
(:mod:`sitl_sim.kernels`), take an :class:`ActuatorCommand` held over one control period, and
expose their truth as a :class:`VehicleState` in ENU world / FLU body, SI units, radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np

from controller import frames
from sitl_sim import kernels
from sitl_sim.disturbance import Disturbance
from sitl_sim.vehicle import VehicleParams


class ActuatorMode(IntEnum):
    """What an :class:`ActuatorCommand` carries."""

    IDLE = kernels.MODE_IDLE  # disarmed: no thrust, no torque
    DIRECT = kernels.MODE_DIRECT  # collective thrust and torque, applied as they are
    ATTITUDE = kernels.MODE_ATTITUDE  # thrust + attitude setpoint, closed by the vehicle's rate loop
    RATES = kernels.MODE_RATES  # thrust + body-rate setpoint


@dataclass
class ActuatorCommand:
    """A command held over one control period.

    thrust [N]; attitude: quaternion FLU->ENU [w,x,y,z]; rates: body FLU [rad/s];
    torque [N m]: u_2 in Euler coordinates for the paper model, body FLU torque for the rigid body.
    """

    mode: ActuatorMode = ActuatorMode.IDLE
    thrust: float = 0.0
    attitude: np.ndarray | None = None  # None: level, heading east (identity)
    rates: np.ndarray | None = None  # None: zero
    torque: np.ndarray | None = None  # None: zero

    def pack(self, out: np.ndarray) -> np.ndarray:
        """Write the kernels' command layout into ``out`` (12 floats)."""
        out[0] = float(self.mode)
        out[1] = self.thrust
        if self.attitude is None:
            out[2:6] = (1.0, 0.0, 0.0, 0.0)
        else:
            out[2:6] = self.attitude
        out[6:9] = 0.0 if self.rates is None else self.rates
        out[9:12] = 0.0 if self.torque is None else self.torque
        return out


@dataclass
class VehicleState:
    """Truth of the vehicle at time t [s]: ENU world, FLU body, SI units, radians."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray  # FLU -> ENU, [w, x, y, z]
    euler: np.ndarray  # ZYX [phi, theta, psi]
    body_rates: np.ndarray  # omega, FLU [rad/s]
    euler_rates: np.ndarray  # d/dt [phi, theta, psi]
    acceleration: np.ndarray  # world [m/s²]
    on_ground: bool
    thrust: float  # collective thrust applied [N]
    rotor_speeds: np.ndarray | None = None
    torque: np.ndarray | None = None  # body torque the rotors make now, FLU [N m] (rigid body; None: as commanded)

    def specific_force(self, gravity: float) -> np.ndarray:
        """What an accelerometer reads, body FLU [m/s²]: Rᵀ (a + g e_z) (on the ground: Rᵀ g e_z)."""
        R = frames.quaternion_to_rotation(self.quaternion)
        return R.T @ (self.acceleration + np.array([0.0, 0.0, gravity]))


@dataclass(frozen=True)
class InitialState:
    """Initial condition in ENU/FLU: position [m], velocity [m/s], ZYX Euler [rad], Euler rates [rad/s]."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)


def pack_params(vehicle: VehicleParams, ground: bool) -> np.ndarray:
    """The flat parameter vector of the kernels (layout in :mod:`sitl_sim.kernels`)."""
    b, r, a = vehicle.body, vehicle.rotors, vehicle.autopilot
    prm = np.zeros(kernels.N_PRM)
    prm[0], prm[1] = b.mass, b.gravity
    prm[2:5] = b.inertia
    prm[5:8] = b.drag_translational
    prm[8:11] = b.drag_rotational
    prm[11], prm[12], prm[13] = r.arm_length, r.yaw_coefficient, r.thrust_coefficient
    prm[14], prm[15], prm[16] = r.omega_max, r.omega_min, r.time_constant
    prm[17] = vehicle.thrust_max
    prm[18:21] = a.attitude_p
    prm[21:24] = a.rate_p
    prm[24:27] = a.rate_i
    prm[27:30] = a.rate_max
    prm[30] = 1.0 if ground else 0.0
    prm[31] = 2.0 * max(a.rate_i)  # rate-integrator limit [rad/s²]
    prm[32:35] = vehicle.torque_max
    return prm


class Plant(Protocol):
    """Template for a plant: truth in ENU/FLU, advanced one control period at a time."""

    name: str
    vehicle: VehicleParams
    t: float

    def reset(self, initial: InitialState, t: float = 0.0) -> None: ...

    def advance(self, dt: float, command: ActuatorCommand, disturbance: Disturbance, t_scenario: float) -> None:
        """Integrate [t, t + dt] holding ``command``; ``t_scenario`` is the disturbance clock at t."""
        ...

    def state(self) -> VehicleState: ...


class _KernelPlant:
    """Shared wrapper around a compiled kernel (state vector, scratch arrays, disturbance samples)."""

    name = "base"
    nx = 0

    def __init__(self, vehicle: VehicleParams, ground: bool = False, physics_rate_hz: float = 1000.0) -> None:
        if physics_rate_hz < 1000.0:
            raise ValueError(f"physics rate must be >= 1000 Hz (RK4 at >= 1 kHz, SPEC §2), got {physics_rate_hz}")
        self.vehicle = vehicle
        self.ground = ground
        self.h = 1.0 / physics_rate_hz
        self.prm = pack_params(vehicle, ground)
        self.x = np.zeros(self.nx)
        self.integ = np.zeros(3)
        self.aux = np.zeros(6)
        self._cmd = np.zeros(12)
        self._zero_dist: dict[int, np.ndarray] = {}  # physics steps -> d = 0 at their stage times (read only)
        self._stage_offsets: dict[int, np.ndarray] = {}  # physics steps -> the RK4 stage times after t [s]
        self.t = 0.0
        self.reset(InitialState())

    @staticmethod
    def steps_per_period(dt: float, physics_rate_hz: float) -> int:
        """Physics steps in one control period; raises if dt is not a whole number of them."""
        n = int(round(dt * physics_rate_hz))
        if n < 1 or abs(n / physics_rate_hz - dt) > 1e-9:
            raise ValueError(
                f"control period {dt} s must be a whole number of physics steps of {1 / physics_rate_hz:g} s; "
                "change --control-period or --physics-rate"
            )
        return n

    def set_ground(self, on: bool, height: float = 0.0) -> None:
        """Switch the ground plane on (at ``height`` [m], ENU z) or off."""
        self.ground = on
        self.prm[30] = 1.0 if on else 0.0
        self.prm[35] = height

    @property
    def touchdown_speed_max(self) -> float:
        """Largest vertical speed [m/s] at which the vehicle met the ground so far."""
        return float(self.aux[4])

    def _steps(self, dt: float) -> int:
        return self.steps_per_period(dt, 1.0 / self.h)

    def advance(self, dt: float, command: ActuatorCommand, disturbance: Disturbance, t_scenario: float) -> None:
        n = self._steps(dt)
        off = getattr(disturbance, "off_between", None)  # over the stage times' span, as sample() would see it
        if t_scenario < 0.0 or (off is not None and off(t_scenario, t_scenario + 2 * n * (0.5 * self.h))):
            dist = self._zero_dist.get(n)
            if dist is None:
                dist = self._zero_dist[n] = np.zeros((2 * n + 1, 6))
        else:
            offsets = self._stage_offsets.get(n)
            if offsets is None:
                offsets = self._stage_offsets[n] = np.arange(2 * n + 1) * (0.5 * self.h)
            dist = disturbance.sample(t_scenario + offsets)
        self._kernel(self.x, command.pack(self._cmd), self.integ, dist, self.prm, self.h, n, self.aux)
        self.t += n * self.h


class PaperPlant(_KernelPlant):
    """SPEC §2 exactly: Euler-angle attitude, J ϑ̈ = -K_ϑ ϑ̇ + u_2 + d_ϑ, ideal actuators (thrust ≤ max)."""

    name = "paper"
    nx = kernels.PAPER_NX
    _kernel = staticmethod(kernels.paper_advance)

    def reset(self, initial: InitialState, t: float = 0.0) -> None:
        self.x[:] = np.concatenate([initial.position, initial.velocity, initial.euler, initial.euler_rates])
        self.integ[:] = 0.0
        self.aux[:] = 0.0
        self.aux[3] = 1.0 if self.ground and initial.position[2] <= 0.0 else 0.0
        self.t = t

    def state(self) -> VehicleState:
        x = self.x
        eul = x[6:9].copy()
        deul = x[9:12].copy()
        return VehicleState(
            t=self.t,
            position=x[0:3].copy(),
            velocity=x[3:6].copy(),
            quaternion=frames.euler_to_quaternion(eul),
            euler=eul,
            body_rates=frames.body_rates_from_euler_rates(eul, deul),
            euler_rates=deul,
            acceleration=self.aux[0:3].copy(),
            on_ground=bool(self.aux[3] > 0.5),
            thrust=float(self.aux[5]),
        )


class RigidBodyPlant(_KernelPlant):
    """Newton-Euler rigid body: quaternion attitude, ω×Jω, four rotors f_i = κ ω_i² through a '+'
    mixer, first-order motor lag, rotor-speed saturation, optional ground plane with a landed state."""

    name = "rigid"
    nx = kernels.RIGID_NX
    _kernel = staticmethod(kernels.rigid_advance)

    def reset(self, initial: InitialState, t: float = 0.0) -> None:
        eul = np.asarray(initial.euler, dtype=float)
        self.x[0:3] = initial.position
        self.x[3:6] = initial.velocity
        self.x[6:10] = frames.euler_to_quaternion(eul)
        self.x[10:13] = frames.body_rates_from_euler_rates(eul, np.asarray(initial.euler_rates, dtype=float))
        self.x[13:17] = 0.0
        self.integ[:] = 0.0
        self.aux[:] = 0.0
        self.aux[3] = 1.0 if self.ground and initial.position[2] <= 0.0 else 0.0
        self.t = t

    def set_rotor_speeds(self, omega: np.ndarray) -> None:
        """Set the four rotor speeds [rad/s] (e.g. to start in a trimmed hover)."""
        self.x[13:17] = omega

    def state(self) -> VehicleState:
        x = self.x
        q = x[6:10] / np.linalg.norm(x[6:10])
        eul = frames.quaternion_to_euler(q)
        omega = x[10:13].copy()
        return VehicleState(
            t=self.t,
            position=x[0:3].copy(),
            velocity=x[3:6].copy(),
            quaternion=q,
            euler=eul,
            body_rates=omega,
            euler_rates=frames.euler_rates_from_body_rates(eul, omega),
            acceleration=self.aux[0:3].copy(),
            on_ground=bool(self.aux[3] > 0.5),
            thrust=float(self.aux[5]),
            rotor_speeds=x[13:17].copy(),
            torque=self.rotor_torque(x[13:17]),
        )

    def rotor_torque(self, omega: np.ndarray) -> np.ndarray:
        """Body torque FLU [N m] of rotor speeds ω (4,) [rad/s] through the '+' layout (as the kernel)."""
        r = self.vehicle.rotors
        f = r.thrust_coefficient * np.asarray(omega, dtype=float) ** 2
        return np.array([r.arm_length * (f[1] - f[3]), r.arm_length * (f[2] - f[0]),
                         r.yaw_coefficient * (f[0] - f[1] + f[2] - f[3])])


PLANTS: dict[str, type[_KernelPlant]] = {"paper": PaperPlant, "rigid": RigidBodyPlant}


def make_plant(model: str, vehicle: VehicleParams, ground: bool, physics_rate_hz: float = 1000.0) -> _KernelPlant:
    """Build the plant called ``model`` ('paper' or 'rigid')."""
    try:
        cls = PLANTS[model]
    except KeyError:
        raise ValueError(f"unknown model {model!r}; choose one of {sorted(PLANTS)}") from None
    return cls(vehicle, ground=ground, physics_rate_hz=physics_rate_hz)
