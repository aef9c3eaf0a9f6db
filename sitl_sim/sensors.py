"""What the vehicle's estimator reports instead of the truth: ``--sensors none|ekf-good|ekf-typical|ekf-poor|FILE``.

A companion never sees the state; it sees an EKF's output (PX4 EKF2, ArduPilot EKF3). Its errors
are modelled the way such an estimator makes them, consistent between a quantity and its rate:

- rates: the filtered gyro: white noise (vibration, sensor noise after the gyro low-pass) plus the
  residual of the estimator's bias estimate (first-order Gauss-Markov, σ and τ);
- attitude: the integral of the white rate noise, pulled back by the estimator's accelerometer and
  magnetometer corrections with time constant ``attitude_tau`` (consistent with the rates at high
  frequency), plus a smooth drift of σ ``attitude_drift`` (a second-order Gauss-Markov process with
  time constant ``attitude_tau``: the tilt error an accelerometer bias leaves, about bias/g), plus a
  small white part (output quantisation);
- velocity: a coloured error (Gauss-Markov σ, τ: GNSS velocity fused into inertial integration)
  plus white noise;
- position: the integral of the velocity error, pulled back by the position aiding with time
  constant ``position_tau``, plus white noise;
- the whole sample ``delay`` seconds old (rounded to control periods), its reported timestamp off by
  a white ``jitter`` (whole milliseconds, as MAVLink carries them), and ``drop`` of the samples lost.

Presets (SI units, radians). Sources: PX4 EKF2 defaults (EKF2_GYR_NOISE 0.015 rad/s, EKF2_GYR_B_NOISE
1e-3 rad/s², EKF2_GPS_V_NOISE 0.3 m/s, EKF2_GPS_P_NOISE 0.5 m, EKF2_TAU_VEL/TAU_POS 0.25 s,
IMU_GYRO_CUTOFF 40 Hz; src/modules/ekf2/*.yaml), PX4 SITL's simulated GNSS (sensor_gps_sim: velocity
σ ≈ 0.024 m/s with τ ≈ 0.2 s, position σ ≈ 0.025-0.037 m), ArduPilot EKF3 defaults (EK3_GYRO_P_NSE
0.015, EK3_VELNE_M_NSE 0.3, EK3_POSNE_M_NSE 0.5, INS_GYRO_FILTER 20 Hz) and IMU noise densities
(ICM-42688-P 2.8 mdps/√Hz, BMI088 14 mdps/√Hz) over a 40-Hz gyro filter; vibration raises the
white rate noise by one to two orders of magnitude on real airframes. Where no source gives a
number (the correlation times, the share of vibration) the preset is an engineering estimate, said
in docs/sensors.md. ``none`` is the truth (the paper scenario's default).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from controller import frames
from sitl_sim.plant import VehicleState
from sitl_sim.preset_file import preset_or_toml

D2R = math.pi / 180.0


class SensorFileError(ValueError):
    """A sensor file or preset that cannot be used; the message says which key and what to do."""


@dataclass(frozen=True)
class SensorModel:
    """Estimator-output errors (σ in SI units and radians; τ, delay, jitter in seconds)."""

    name: str = "none"
    rate_white: float = 0.0  # [rad/s] per sample
    rate_bias: float = 0.0  # [rad/s] Gauss-Markov σ
    rate_bias_tau: float = 100.0  # [s]
    attitude_white: float = 0.0  # [rad] per sample
    attitude_drift: float = 0.0  # [rad] σ of the smooth drift
    attitude_tau: float = 20.0  # [s] the drift's time constant; how fast integrated rate noise is pulled back
    velocity_white: float = 0.0  # [m/s] per sample
    velocity_gm: float = 0.0  # [m/s] Gauss-Markov σ
    velocity_tau: float = 3.0  # [s]
    position_white: float = 0.0  # [m] per sample
    position_tau: float = 30.0  # [s] how fast the aiding pulls the integrated velocity error back
    delay: float = 0.0  # [s] age of every sample
    jitter: float = 0.0  # [s] σ of the reported timestamp's error
    drop: float = 0.0  # probability that a sample is not sent at all

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "name":
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise SensorFileError(f"sensor model {self.name!r}: {f.name} must be a finite number >= 0, got {v!r}")
        for tau in ("rate_bias_tau", "attitude_tau", "velocity_tau", "position_tau"):
            if getattr(self, tau) <= 0:
                raise SensorFileError(f"sensor model {self.name!r}: {tau} must be > 0 s")
        if self.drop >= 0.5:
            raise SensorFileError(f"sensor model {self.name!r}: drop must be below 0.5 (a probability), got {self.drop}")

    @property
    def perfect(self) -> bool:  # noqa: D102
        return all(getattr(self, f.name) == 0.0 for f in fields(self)
                   if f.name not in ("name", "rate_bias_tau", "attitude_tau", "velocity_tau", "position_tau"))

    def to_toml(self) -> str:
        return "\n".join(f"{k} = {v!r}" if isinstance(v, str) else f"{k} = {float(v)!r}" for k, v in asdict(self).items()) + "\n"


PRESETS: dict[str, SensorModel] = {
    "none": SensorModel(),
    # RTK or motion capture, an isolated ICM-42688-class IMU, a wired link
    "ekf-good": SensorModel("ekf-good", rate_white=0.003, rate_bias=0.0002, rate_bias_tau=300.0,
                            attitude_white=0.01 * D2R, attitude_drift=0.1 * D2R, attitude_tau=30.0,
                            velocity_white=0.005, velocity_gm=0.01, velocity_tau=1.0, position_white=0.003,
                            position_tau=10.0, delay=0.0, jitter=0.0003, drop=0.0005),
    # standard GNSS and magnetometer, a Pixhawk-class IMU on a soft mount, a UART link
    "ekf-typical": SensorModel("ekf-typical", rate_white=0.01, rate_bias=0.001, rate_bias_tau=120.0,
                               attitude_white=0.03 * D2R, attitude_drift=0.3 * D2R, attitude_tau=20.0,
                               velocity_white=0.015, velocity_gm=0.03, velocity_tau=1.0, position_white=0.01,
                               position_tau=30.0, delay=0.01, jitter=0.001, drop=0.005),
    # multipath, vibration, magnetic interference, a loaded radio link
    "ekf-poor": SensorModel("ekf-poor", rate_white=0.03, rate_bias=0.003, rate_bias_tau=60.0,
                            attitude_white=0.1 * D2R, attitude_drift=1.0 * D2R, attitude_tau=10.0,
                            velocity_white=0.05, velocity_gm=0.1, velocity_tau=2.0, position_white=0.03,
                            position_tau=30.0, delay=0.03, jitter=0.003, drop=0.05),
}


def load_sensors(spec: str | None) -> SensorModel:
    """A preset name or a TOML file with :class:`SensorModel` keys (``uav-sitl --print-sensors NAME``)."""
    if spec is None or spec == "none":
        return PRESETS["none"]
    data = preset_or_toml(spec, PRESETS, "sensor", SensorFileError)
    if isinstance(data, SensorModel):
        return data
    path = Path(spec)
    known = {f.name for f in fields(SensorModel)} | {"base"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise SensorFileError(f"sensor file {spec}: unknown key(s) {unknown}; known keys: {sorted(known)}")
    base_name = str(data.pop("base", "none"))
    if base_name not in PRESETS:
        raise SensorFileError(f"sensor file {spec}: base {base_name!r} is not a preset; choose one of {', '.join(PRESETS)}")
    try:
        return replace(PRESETS[base_name], **{**data, "name": str(data.get("name", path.stem))})
    except TypeError as exc:
        raise SensorFileError(f"sensor file {spec}: {exc}") from None


@dataclass
class Measurement:
    """One estimator output: the state it reports (ENU/FLU) and the timestamp it carries [ms]."""

    state: VehicleState
    time_ms: int


class Sensors:
    """Seeded error processes of one vehicle; ``measure(state, t_ms)`` once per control period.

    Returns None when the sample is lost. Deterministic for a seed: the same flight gets the same errors.
    """

    def __init__(self, model: SensorModel, dt: float, seed: int = 0) -> None:
        self.model = model
        self.dt = float(dt)
        self.rng = np.random.default_rng(seed)
        self.rate_bias = self.rng.normal(0.0, model.rate_bias, 3) if model.rate_bias > 0 else np.zeros(3)
        self.att_err = np.zeros(3)  # [rad] integrated white rate noise (pulled back)
        self.att_drift = np.zeros((2, 3))  # [rad, rad/s] the smooth drift and its rate
        self.vel_gm = self.rng.normal(0.0, model.velocity_gm, 3) if model.velocity_gm > 0 else np.zeros(3)
        self.pos_err = np.zeros(3)  # [m] integrated velocity error
        self._queue: list[tuple[VehicleState, int]] = []  # the last delay/dt + 1 outputs
        self.lost = 0
        self.samples = 0
        self._perfect = model.perfect  # (the model is frozen: asked once, not every period)

    @staticmethod
    def _gm(x: np.ndarray, sigma: float, tau: float, h: float, rng: np.random.Generator) -> np.ndarray:
        if sigma <= 0:
            return x
        a = math.exp(-h / tau)
        return a * x + sigma * math.sqrt(1.0 - a * a) * rng.normal(0.0, 1.0, 3)

    def measure(self, st: VehicleState, t_ms: int) -> Measurement | None:
        m, h, rng = self.model, self.dt, self.rng
        self.samples += 1
        if self._perfect:
            return Measurement(st, t_ms)
        # error processes advance every period, whether or not the sample is then sent
        self.rate_bias = self._gm(self.rate_bias, m.rate_bias, m.rate_bias_tau, h, rng)
        white = m.rate_white * rng.normal(0.0, 1.0, 3)
        rate_err = self.rate_bias + white
        # the angle error integrates the white rate noise (Euler coordinates) and is pulled back ...
        deul = frames.euler_rates_from_body_rates(st.euler, st.body_rates + white) - st.euler_rates
        self.att_err = self.att_err + h * (deul - self.att_err / m.attitude_tau)
        # ... plus a smooth drift: x'' + 2x'/τ + x/τ² = w, stationary σ² = q τ³ / 4
        if m.attitude_drift > 0:
            tau = m.attitude_tau
            x, v = self.att_drift
            q = 4.0 * m.attitude_drift ** 2 / tau ** 3
            v = v + h * (-2.0 * v / tau - x / tau ** 2) + math.sqrt(q * h) * rng.normal(0.0, 1.0, 3)
            self.att_drift = np.stack([x + h * v, v])
        eul = st.euler + self.att_err + self.att_drift[0] + m.attitude_white * rng.normal(0.0, 1.0, 3)
        eul[2] = frames.wrap_pi(eul[2])
        self.vel_gm = self._gm(self.vel_gm, m.velocity_gm, m.velocity_tau, h, rng)
        vel_err = self.vel_gm + m.velocity_white * rng.normal(0.0, 1.0, 3)
        self.pos_err = self.pos_err + h * (self.vel_gm - self.pos_err / m.position_tau)
        pos = st.position + self.pos_err + m.position_white * rng.normal(0.0, 1.0, 3)
        rates = st.body_rates + rate_err
        out = replace(st, position=pos, velocity=st.velocity + vel_err, euler=eul, quaternion=frames.euler_to_quaternion(eul),
                      body_rates=rates, euler_rates=frames.euler_rates_from_body_rates(eul, rates))
        # jitter of the stamp, whole ms, kept under half a period so stamps stay in order
        half = max(int(round(500.0 * h)) - 1, 0)
        stamp = t_ms + (min(max(int(round(rng.normal(0.0, m.jitter) * 1000.0)), -half), half) if m.jitter > 0 else 0)
        lost = m.drop > 0 and rng.random() < m.drop
        lag = int(round(m.delay / h))
        self._queue.append((out, t_ms))
        if len(self._queue) > lag + 1:
            self._queue.pop(0)
        if lost:
            self.lost += 1
            return None
        # an estimator stamps its output "now" although the state it shows is older (filter lag)
        return Measurement(self._queue[0][0], stamp)
