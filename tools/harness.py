"""In-process flight: the ``sitl_sim`` plant and a controller, no sockets, same signals as MAVLink.

Each control period the plant's truth is turned into exactly the telemetry fields the SITL sends
(NED/FRD, float32 as on the wire), converted back by the bridge's boundary code, fed to the
controller, and its commands are quantised as SET_ACTUATOR_CONTROL_TARGET would carry them
(normalised, float32, clamped) before the plant holds them for the period. So what converges here
converges in flight over MAVLink.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from bridge.telemetry import telemetry_from_ned
from controller import frames
from controller.consistent_velocity import ConsistentVelocity
from controller.metrics import FlightMetrics, flight_metrics
from controller.tracking import ControlOutput, Telemetry
from sitl_sim import kernels
from sitl_sim.plant import ActuatorCommand, ActuatorMode, make_plant
from sitl_sim.scenario import make_scenario
from sitl_sim.sensors import PRESETS, SensorModel, Sensors
from sitl_sim.vehicle import VehicleParams, load_vehicle


@dataclass
class FlightLog:
    """Per-tick records of an in-process flight (ENU/FLU, SI) and its metrics."""

    t: np.ndarray
    position: np.ndarray
    ref_position: np.ndarray
    euler: np.ndarray
    ref_euler: np.ndarray
    xi1: np.ndarray
    xi2: np.ndarray
    u1: np.ndarray
    u2: np.ndarray
    thrust: np.ndarray
    learned: np.ndarray  # (N, 2) bool
    truth_disturbance: np.ndarray  # (N, 6) d_ζ, d_ϑ applied by the plant (evaluation only)
    metrics: FlightMetrics
    wall_s: float
    controller_s: float
    tick_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # controller time of each tick [s]
    extra: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)  # the plant's state at each tick (evaluation only): position,
    #   velocity, euler, euler_rates (N, 3); the rigid body's thrust (N,) [N] and body torque (N, 3) [N m] its rotors made

    def identified_games(self, vehicle: VehicleParams, nominal: VehicleParams, t_from: float = 10.0,
                         calm_margin: float | None = 6.0, attitude_terms: str = "none"):
        """The games of the plant as flown, identified from this flight's truth (tools.ground_truth).

        ``calm_margin``: leave out the intervals within this many seconds of an external disturbance
        (the conditions a model-free learner learns in; None keeps them); ``attitude_terms``: the known
        nonlinear signals fitted beside the attitude game (tools.ground_truth.identify_games). Raises ValueError when fewer
        than 500 ticks are left to identify from (a flight shorter than about ``t_from`` + 5 s)."""
        from tools.ground_truth import identify_games

        tr = self.truth
        mask = self.t[:-1] >= t_from
        if calm_margin is not None:
            on = np.any(self.truth_disturbance != 0.0, axis=1)
            k = int(round(calm_margin / max(float(self.t[1] - self.t[0]), 1e-9)))
            c = np.concatenate([[0], np.cumsum(on)])  # any disturbance within k ticks either side of each tick
            i = np.arange(len(on))
            near = c[np.minimum(i + k + 1, len(on))] - c[np.maximum(i - k, 0)] > 0
            mask &= ~near[:-1]
        if np.count_nonzero(mask) < 500:
            raise ValueError(f"only {np.count_nonzero(mask)} ticks after {t_from:g} s away from disturbances: too few to "
                             "identify the plant's games from")
        return identify_games(self.t, tr["velocity"], tr["euler"], tr["euler_rates"], self.thrust, self.u2,
                              self.truth_disturbance[:, :3], self.truth_disturbance[:, 3:], nominal.body.mass,
                              vehicle.body.gravity, mask=mask, realised=(tr["thrust"], tr["torque"]) if "thrust" in tr else None,
                              attitude_terms=attitude_terms)


class Controller:
    """What the harness flies: ``tick(Telemetry) -> ControlOutput``."""

    def tick(self, tel: Telemetry) -> ControlOutput: ...


def fly(
    controller: Controller,
    model: str = "paper",
    scenario: str = "paper",
    duration: float = 150.0,
    vehicle: VehicleParams | None = None,
    dt: float = 0.01,
    progress=None,  # noqa: ANN001 - callable(fraction) or None
    disturbance_file: str | None = None,
    sensors: SensorModel | None = None,
    sensor_seed: int = 0,
    velocity_bandwidth: float | None = None,
    disturbance_scale: float = 1.0,
) -> FlightLog:
    """Fly ``duration`` seconds of ``scenario`` on plant ``model`` with ``controller`` (``disturbance_file``:
    a CSV profile replacing the scenario's disturbance, as ``uav-sitl --disturbance``; ``sensors``: what the
    estimator reports instead of the truth, as ``uav-sitl --sensors``, seeded by ``sensor_seed``;
    ``velocity_bandwidth``: fly on a velocity made consistent with the position, as ``uav-ctl
    --velocity-bandwidth``; ``disturbance_scale``: the paper scenario's a(t) times this). A lost
    sample is a tick the controller never sees: the last command is held, and the tick's record repeats
    the previous one."""
    vehicle = vehicle or load_vehicle()
    meter = Sensors(sensors or PRESETS["none"], dt, sensor_seed)
    consistent = ConsistentVelocity(omega=velocity_bandwidth) if velocity_bandwidth else None
    scn = make_scenario(scenario, vehicle, disturbance_file, disturbance_scale)
    plant = make_plant(model, vehicle, ground=scn.ground)
    plant.reset(scn.initial)
    fmax, tmax, g = vehicle.thrust_max, vehicle.torque_max, vehicle.body.gravity
    # the companion normalises by the maxima it read as float32 parameters (UAV_THR_MAX, UAV_TRQ_MAX_*)
    fmax32, tmax32 = float(np.float32(fmax)), np.asarray(tmax, dtype=np.float32).astype(float)
    n = int(round(duration / dt))
    rec = {k: [] for k in ("pos", "ref", "eul", "refeul", "xi1", "xi2", "u1", "u2", "F", "learned",
                           "t_pos", "t_vel", "t_eul", "t_eulr", "t_F", "t_tau")}
    f = np.empty(19)
    wall0 = time.perf_counter()
    ctrl_s = 0.0
    tick_s = np.empty(n)
    cmd = out = None
    for k in range(n):
        t = round(k * dt, 9)  # the clock of the vehicle and of MAVLink stamps (ms): the same disturbance samples
        st = plant.state()
        meas = meter.measure(st, int(round(t * 1000)))
        tick_s[k] = 0.0
        if meas is not None or out is None:
            ms = meas.state if meas is not None else st
            kernels.ned_telemetry(ms.quaternion, ms.body_rates, ms.position, ms.velocity, ms.acceleration, g, f)
            w = f.astype(np.float32).astype(float)  # what MAVLink's float fields carry
            tel = telemetry_from_ned(meas.time_ms / 1000.0 if meas is not None else t, w[10:13], w[13:16], w[0:3], w[3:6])
            if consistent is not None:  # as the companion does (bridge.companion._fly_tick)
                tel = replace(tel, velocity=consistent.update(tel.t, tel.position, tel.velocity))
            c0 = time.perf_counter()
            out = controller.tick(tel)
            tick_s[k] = time.perf_counter() - c0
            ctrl_s += tick_s[k]
            thrust = float(np.float32(min(max(out.thrust / fmax32, 0.0), 1.0)))
            tq = np.clip(frames.flu_to_frd(out.torque) / tmax32, -1.0, 1.0).astype(np.float32).astype(float)
            cmd = ActuatorCommand(ActuatorMode.DIRECT, thrust=thrust * fmax, torque=frames.frd_to_flu(tq) * tmax)
        plant.advance(dt, cmd, scn.disturbance, t)
        rec["pos"].append(tel.position)
        rec["ref"].append(out.reference.pos)
        rec["eul"].append(tel.euler)
        rec["refeul"].append(out.attitude_ref)
        rec["xi1"].append(out.xi1)
        rec["xi2"].append(out.xi2)
        rec["u1"].append(out.u1)
        rec["u2"].append(out.u2)
        rec["F"].append(out.thrust)
        rec["learned"].append(out.learned)
        rec["t_pos"].append(st.position)
        rec["t_vel"].append(st.velocity)
        rec["t_eul"].append(st.euler)
        rec["t_eulr"].append(st.euler_rates)
        if st.torque is not None:  # what the actuators make at this instant (they lag the command)
            rec["t_F"].append(st.thrust)
            rec["t_tau"].append(st.torque)
        if progress is not None and k % 500 == 0:
            progress(k / n)
    wall = time.perf_counter() - wall0
    arr = {k: np.array(v) for k, v in rec.items()}
    ts = np.arange(n) * dt
    arr["d"] = scn.disturbance.sample(ts)
    metrics = flight_metrics(ts, arr["xi1"], arr["u1"], arr["xi2"], arr["u2"], arr["xi2"][:, 2], dt)
    truth = {"position": arr["t_pos"], "velocity": arr["t_vel"], "euler": arr["t_eul"], "euler_rates": arr["t_eulr"]}
    if len(rec["t_F"]):
        truth.update(thrust=arr["t_F"], torque=arr["t_tau"])
    return FlightLog(ts, arr["pos"], arr["ref"], arr["eul"], arr["refeul"], arr["xi1"], arr["xi2"], arr["u1"],
                     arr["u2"], arr["F"], arr["learned"], arr["d"], metrics, wall, ctrl_s, tick_s, truth=truth)
