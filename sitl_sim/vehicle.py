"""Vehicle description: the parameters of SPEC §2 plus rotor and autopilot data, from a TOML file.

The file is the user's to copy and edit (``uav-sitl --print-vehicle > mine.toml``). Frames FLU body /
ENU world, SI units, radians. Unknown keys are errors, so a typo never silently keeps a default.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path

import numpy as np

DEFAULT_VEHICLE = "paper_quad.toml"


class VehicleFileError(ValueError):
    """A vehicle file that cannot be used; the message says which key and what to do."""


def _vec3(value: object, name: str, positive: bool = False) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise VehicleFileError(f"{name} must be a list of 3 numbers, got {value!r}")
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise VehicleFileError(f"{name} must be a list of 3 numbers, got {value!r}")
    out = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in out) or (positive and min(out) <= 0):
        raise VehicleFileError(f"{name} must be 3 finite numbers{' > 0' if positive else ''}, got {value!r}")
    return out  # type: ignore[return-value]


def _num(value: object, name: str, minimum: float | None = 0.0, strict: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise VehicleFileError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (minimum is not None and (v <= minimum if strict else v < minimum)):
        raise VehicleFileError(f"{name} must be a finite number {'>' if strict else '>='} {minimum:g}, got {value!r}")
    return v


@dataclass(frozen=True)
class BodyParams:
    """Rigid body: mass [kg], gravity [m/s²], principal inertia [kg m²], linear drags."""

    mass: float = 2.33
    gravity: float = 9.8
    inertia: tuple[float, float, float] = (0.16, 0.16, 0.32)
    drag_translational: tuple[float, float, float] = (0.01, 0.01, 0.01)
    drag_rotational: tuple[float, float, float] = (0.015, 0.015, 0.015)


@dataclass(frozen=True)
class RotorParams:
    """'+' quad rotors: arm l [m], yaw coefficient c [m], kappa [N/(rad/s)²], speeds [rad/s], lag [s]."""

    arm_length: float = 0.4
    yaw_coefficient: float = 0.05
    thrust_coefficient: float = 1.41e-5
    omega_max: float = 900.0
    omega_min: float = 0.0
    time_constant: float = 0.02


@dataclass(frozen=True)
class AutopilotGains:
    """The SITL's own PX4-style cascade (attitude P, rate PI, position P, velocity PI)."""

    attitude_p: tuple[float, float, float] = (6.0, 6.0, 3.0)
    rate_p: tuple[float, float, float] = (18.0, 18.0, 8.0)
    rate_i: tuple[float, float, float] = (4.0, 4.0, 2.0)
    rate_max: tuple[float, float, float] = (3.5, 3.5, 2.0)
    position_p: tuple[float, float, float] = (1.0, 1.0, 1.2)
    velocity_p: tuple[float, float, float] = (2.0, 2.0, 3.0)
    velocity_i: tuple[float, float, float] = (0.4, 0.4, 0.8)
    velocity_max: tuple[float, float, float] = (3.0, 3.0, 1.5)
    tilt_max: float = 0.6
    land_speed: float = 0.7


@dataclass(frozen=True)
class VehicleParams:
    """Everything the SITL needs to know about the airframe (and the companion's nominal model)."""

    name: str = "paper-quad"
    body: BodyParams = field(default_factory=BodyParams)
    rotors: RotorParams = field(default_factory=RotorParams)
    autopilot: AutopilotGains = field(default_factory=AutopilotGains)
    source: str = "<defaults>"

    # ----- derived quantities -----
    @property
    def rotor_thrust_max(self) -> float:
        """Maximum thrust of one rotor [N]."""
        return self.rotors.thrust_coefficient * self.rotors.omega_max**2

    @property
    def thrust_max(self) -> float:
        """Maximum collective thrust [N]; SET_ATTITUDE_TARGET thrust 1.0 means this."""
        return 4.0 * self.rotor_thrust_max

    @property
    def hover_thrust(self) -> float:
        """Normalised hover thrust m g / thrust_max (PX4's MPC_THR_HOVER)."""
        return self.body.mass * self.body.gravity / self.thrust_max

    @property
    def torque_max(self) -> np.ndarray:
        """Torque [N m] meant by a normalised roll/pitch/yaw command of 1: l f_max, l f_max, 2 c f_max."""
        f = self.rotor_thrust_max
        return np.array([self.rotors.arm_length * f, self.rotors.arm_length * f, 2 * self.rotors.yaw_coefficient * f])

    @property
    def mixer(self) -> np.ndarray:
        """4x4 matrix from rotor thrusts f_1..f_4 [N] to [F, tau_x, tau_y, tau_z] (FLU body)."""
        l, c = self.rotors.arm_length, self.rotors.yaw_coefficient
        return np.array([[1.0, 1.0, 1.0, 1.0], [0.0, l, 0.0, -l], [-l, 0.0, l, 0.0], [c, -c, c, -c]])

    def to_toml(self) -> str:
        """The vehicle as a TOML document that :func:`load_vehicle` reads back."""
        lines = [f"name = {json.dumps(self.name)}"]
        for section in ("body", "rotors", "autopilot"):
            lines.append(f"\n[{section}]")
            for key, value in asdict(getattr(self, section)).items():
                if isinstance(value, (list, tuple)):
                    value = "[" + ", ".join(repr(float(v)) for v in value) + "]"
                else:
                    value = repr(float(value))
                lines.append(f"{key} = {value}")
        return "\n".join(lines) + "\n"


def _section(cls: type, data: object, name: str) -> object:
    if data is None:
        return cls()
    if not isinstance(data, dict):
        raise VehicleFileError(f"[{name}] must be a table")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise VehicleFileError(f"[{name}] has unknown key(s) {unknown}; known keys: {sorted(known)}")
    kwargs = {}
    for key, value in data.items():
        default = getattr(cls(), key)
        label = f"[{name}] {key}"
        if isinstance(default, tuple):
            kwargs[key] = _vec3(value, label, positive=key not in ("drag_translational", "drag_rotational"))
            if key in ("drag_translational", "drag_rotational") and min(kwargs[key]) < 0:
                raise VehicleFileError(f"{label} must be >= 0, got {value!r}")
        else:
            strict = key not in ("omega_min",)
            kwargs[key] = _num(value, label, 0.0, strict=strict)
    return cls(**kwargs)


def vehicle_from_dict(data: dict, source: str = "<dict>") -> VehicleParams:
    """Build and validate :class:`VehicleParams` from a parsed TOML/JSON mapping."""
    unknown = sorted(set(data) - {"name", "body", "rotors", "autopilot"})
    if unknown:
        raise VehicleFileError(f"{source}: unknown top-level key(s) {unknown}; expected name, [body], [rotors], [autopilot]")
    try:
        vehicle = VehicleParams(
            name=str(data.get("name", "vehicle")),
            body=_section(BodyParams, data.get("body"), "body"),  # type: ignore[arg-type]
            rotors=_section(RotorParams, data.get("rotors"), "rotors"),  # type: ignore[arg-type]
            autopilot=_section(AutopilotGains, data.get("autopilot"), "autopilot"),  # type: ignore[arg-type]
            source=source,
        )
    except VehicleFileError as exc:
        raise VehicleFileError(f"{source}: {exc}") from None
    if vehicle.rotors.omega_min >= vehicle.rotors.omega_max:
        raise VehicleFileError(f"{source}: [rotors] omega_min must be below omega_max")
    if not 0.05 < vehicle.hover_thrust < 0.95:
        raise VehicleFileError(
            f"{source}: hover thrust is {vehicle.hover_thrust:.0%} of the maximum; "
            "raise [rotors] omega_max or thrust_coefficient (or lower the mass) so it lies within 5-95 %"
        )
    return vehicle


def load_vehicle(path: str | Path | None = None) -> VehicleParams:
    """Read a vehicle file, TOML or (by the ``.json`` suffix) JSON with the same tables (``None``: the
    packaged paper quadrotor). Every problem is a :class:`VehicleFileError` naming the file."""
    if path is None:
        text = resources.files("sitl_sim.vehicles").joinpath(DEFAULT_VEHICLE).read_text()
        return vehicle_from_dict(tomllib.loads(text), f"<builtin {DEFAULT_VEHICLE}>")
    source = str(path)
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise VehicleFileError(f"cannot read vehicle file {source}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise VehicleFileError(f"vehicle file {source} is not a text file (TOML, or JSON named .json); "
                               "start from the output of uav-sitl --print-vehicle") from None
    if source.lower().endswith(".json"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise VehicleFileError(f"vehicle file {source} is not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise VehicleFileError(f"vehicle file {source}: the top level must be an object")
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise VehicleFileError(f"vehicle file {source} is not valid TOML: {exc}") from None
    if not data:  # an empty file (or /dev/null) would silently be the paper quadrotor
        raise VehicleFileError(f"vehicle file {source} is empty: nothing in it describes a vehicle; start from the "
                               "output of uav-sitl --print-vehicle")
    try:
        return vehicle_from_dict(data, source)
    except VehicleFileError as exc:
        raise VehicleFileError(f"vehicle file {exc}") from None  # the message starts with the file name


def default_vehicle_text() -> str:
    """The packaged vehicle file, comments included (for ``uav-sitl --print-vehicle``)."""
    return resources.files("sitl_sim.vehicles").joinpath(DEFAULT_VEHICLE).read_text()
