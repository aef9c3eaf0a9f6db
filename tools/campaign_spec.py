"""A campaign file (TOML) and its plan: the flights it asks for, each with a stable id.

A campaign file has two tables::

    [campaign]
    name = "robustness"
    duration = 60.0            # [s] simulated per flight
    flights = 720              # optional: the number of flights the factors must make (a check)
    metrics = ["J1", "J2", "rms_pos", "rms_pos_after_10s"]   # optional (default: all of FlightMetrics)
    sample_seed = 0            # optional: seeds the draws of the distributions

    [factors]
    controller = ["r3f2-irl", "r3f2-irl-ff", "pid"]   # a list: a grid; one value: fixed
    mass_scale = {uniform = [0.6, 1.4]}              # a table: drawn for each flight
    inertia_scale_x = {uniform = [0.6, 1.4]}         # each axis apart (x, y, z; times inertia_scale)
    sensors = ["none", "ekf-good", "ekf-typical"]
    disturbance_scale = [0.0, 1.0, 2.0]              # the paper scenario's a(t) times this
    seed = {first = 0, count = 20}                   # or a list of whole numbers

The plan is the full grid of the listed values times the seeds. A distribution is drawn from a
generator keyed by the seed, the factor and ``sample_seed`` only: every flight with the same seed
flies the same drawn plant, whatever its controller, sensors or scenario (common random numbers: the
controllers are compared on the same plants). So the plan is a deterministic function of the file,
and adding a seed leaves every other flight as it was. A flight's id is a short hash of the canonical
JSON of everything it is flown with.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from controller.factory import CONTROLLERS
from controller.metrics import FlightMetrics
from tools.flight_case import LEARNING, MF, PAPER, FlightCase, canonical

METRICS = tuple(f.name for f in fields(FlightMetrics))
MODELS = ("paper", "rigid")
SCENARIOS = ("paper", "calm")  # the harness's scenarios with the figure eight: with and without disturbance
CONTROLLER_NAMES = CONTROLLERS + tuple(n + s for n in LEARNING for s in (MF, PAPER))
#: each axis' inertia and rotational drag over the whole body's scale (x, y, z of FLU body): drawn apart, they
#: make plants whose axes differ, as real vehicles' do
AXIS_SCALES = tuple(f"{q}_scale_{a}" for q in ("inertia", "drag_rot") for a in "xyz")
SCALES = ("mass_scale", "inertia_scale", "drag_rot_scale", *AXIS_SCALES, "disturbance_scale")
ZERO_SCALES = ("disturbance_scale",)  # scales that may be 0 (no disturbance); the plant's must be > 0
FACTORS = ("controller", "model", "scenario", "sensors", *SCALES, "seed")  # the order of the grid
DEFAULTS = {"model": "paper", "scenario": "paper", "sensors": "none", "mass_scale": 1.0, "inertia_scale": 1.0,
            "drag_rot_scale": 1.0, **{f: 1.0 for f in AXIS_SCALES}, "disturbance_scale": 1.0, "seed": [0]}
# added after campaigns were run: left out of a flight's id at their default, so those flights keep their ids
LATER_FIELDS = {"disturbance_scale": 1.0, **{f: 1.0 for f in AXIS_SCALES}}
ID_LENGTH = 12  # hex digits of the flight id (48 bits: a collision among 10⁵ flights has odds ~2e-5)
# factors people reach for that the in-process flight does not have, and what to use instead
NOT_FACTORS = {
    "disturbance": "use disturbance_scale = [0.0, 1.0, 2.0] (the paper's a(t) times each) or scenario = "
                   "[\"paper\", \"calm\"]; a disturbance file is not a campaign factor",
    "disturbance_amplitude": "it is called disturbance_scale (the paper's a(t) times it)",
}
CAMPAIGN_KEYS = ("name", "duration", "flights", "metrics", "sample_seed")


class CampaignFileError(ValueError):
    """A campaign file that cannot be planned; the message says where, why and what to do."""


def _sensor_presets() -> tuple[str, ...]:
    from sitl_sim.sensors import PRESETS

    return tuple(PRESETS)


@dataclass(frozen=True)
class Distribution:
    """A factor drawn per flight: ``kind`` 'uniform' (``a``, ``b``: the bounds) or 'normal' (``a``: mean,
    ``b``: standard deviation)."""

    kind: str
    a: float
    b: float

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.a, self.b) if self.kind == "uniform" else rng.normal(self.a, self.b))


@dataclass(frozen=True)
class Flight:
    """One flight of the plan: its id and what it is flown with."""

    id: str
    case: FlightCase

    @property
    def factors(self) -> dict:
        """The flight's factor values (seed included), as the result columns hold them."""
        c = self.case
        return {"controller": c.controller, "model": c.model, "scenario": c.scenario, "sensors": c.sensors,
                "mass_scale": c.mass_scale, "inertia_scale": c.inertia_scale, "drag_rot_scale": c.drag_rot_scale,
                **{f: getattr(c, f) for f in AXIS_SCALES}, "disturbance_scale": c.disturbance_scale, "seed": c.seed}


@dataclass(frozen=True)
class Campaign:
    """A parsed campaign file: ``grid`` holds each listed factor's values (one value: a list of one),
    ``drawn`` each distribution; ``duration`` [s] per flight; ``metrics``: the FlightMetrics kept."""

    name: str
    duration: float
    metrics: tuple[str, ...]
    grid: dict[str, tuple]
    drawn: dict[str, Distribution]
    sample_seed: int = 0
    flights: int | None = None
    source: str = "<campaign>"

    def plan(self) -> tuple[Flight, ...]:
        """Every flight, in grid order (factors in :data:`FACTORS` order, seeds innermost)."""
        names = [f for f in FACTORS if f in self.grid]
        out = []
        for values in itertools.product(*(self.grid[n] for n in names)):
            cell = dict(zip(names, values))
            seed = cell.pop("seed")
            for factor, dist in sorted(self.drawn.items()):
                key = _canonical({"seed": seed, "factor": factor, "sample_seed": self.sample_seed})
                rng = np.random.default_rng(int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little"))
                value = dist.draw(rng)
                if not _in_range(factor, value):
                    raise CampaignFileError(
                        f"{self.source}: [factors] {factor} drew {value:g} for seed {seed}, a scale must be "
                        f"{_range_text(factor)}; narrow the distribution")
                cell[factor] = value
            case = FlightCase(duration=self.duration, seed=int(seed), **cell)
            out.append(Flight(flight_id(case), case))
        ids = [f.id for f in out]
        if len(set(ids)) != len(ids):
            raise CampaignFileError(f"{self.source}: two flights of the plan are the same flight; list each value once")
        return tuple(out)


def _canonical(obj: object) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def flight_id(case: FlightCase) -> str:
    """A short hash of the canonical JSON of everything ``case`` is flown with (the
    :data:`LATER_FIELDS` left out at their default). The controller is hashed as it was named before the
    model-free learner became the default: ``NAME/mf`` as itself, ``NAME/paper`` as the bare ``NAME``
    that meant it then, so every flight keeps its id and an id never changes its learner."""
    d = {k: v for k, v in asdict(case).items() if not (k in LATER_FIELDS and v == LATER_FIELDS[k])}
    d["controller"] = canonical(case.controller).removesuffix(PAPER)
    return hashlib.sha256(_canonical(d).encode()).hexdigest()[:ID_LENGTH]


def _fail(source: str, what: str) -> CampaignFileError:
    return CampaignFileError(f"{source}: {what}")


def _in_range(name: str, v: float) -> bool:
    """A scale's allowed values: > 0, or >= 0 for those of :data:`ZERO_SCALES`."""
    return v >= 0 if name in ZERO_SCALES else v > 0


def _range_text(name: str) -> str:
    return ">= 0" if name in ZERO_SCALES else "> 0"


def _scale(source: str, name: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not _in_range(name, v):
        raise _fail(source, f"[factors] {name} = {v!r}: a scale must be a finite number {_range_text(name)} (1.0: nominal)")
    return float(v)


def _value(source: str, name: str, v: object) -> object:
    """One grid value of factor ``name``, checked."""
    if name in SCALES:
        return _scale(source, name, v)
    if name == "seed":
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise _fail(source, f"[factors] seed = {v!r}: seeds are whole numbers >= 0")
        return v
    choices = {"controller": CONTROLLER_NAMES, "model": MODELS, "scenario": SCENARIOS,
               "sensors": _sensor_presets()}[name]
    if v not in choices:
        hint = (" (a sensor file is not a campaign factor: the workers may not see it)" if name == "sensors" else "")
        raise _fail(source, f"[factors] {name} = {v!r} is not one of {', '.join(choices)}{hint}")
    return canonical(v) if name == "controller" else v


def _factor(source: str, name: str, spec: object) -> tuple | Distribution:
    if name == "seed" and isinstance(spec, dict):
        if set(spec) - {"first", "count"} or "count" not in spec:
            raise _fail(source, "[factors] seed: give a list of seeds or {first = 0, count = N}")
        first, n = spec.get("first", 0), spec["count"]
        if not all(isinstance(x, int) and not isinstance(x, bool) for x in (first, n)) or first < 0 or n < 1:
            raise _fail(source, f"[factors] seed = {spec!r}: first must be a whole number >= 0 and count >= 1")
        return tuple(range(first, first + n))
    if isinstance(spec, dict):
        if name not in SCALES:
            raise _fail(source, f"[factors] {name}: only the scales ({', '.join(SCALES)}) can be drawn; "
                                f"give a list of values")
        if len(spec) != 1 or next(iter(spec)) not in ("uniform", "normal"):
            raise _fail(source, f"[factors] {name} = {spec!r}: a distribution is {{uniform = [LOW, HIGH]}} or "
                                f"{{normal = [MEAN, SD]}}")
        kind, ab = next(iter(spec.items()))
        if (not isinstance(ab, list) or len(ab) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in ab)):
            raise _fail(source, f"[factors] {name}: {kind} takes two finite numbers, got {ab!r}")
        a, b = float(ab[0]), float(ab[1])
        if kind == "uniform" and not (_in_range(name, a) and a < b):
            raise _fail(source, f"[factors] {name}: uniform = [LOW, HIGH] needs 0 {'<=' if name in ZERO_SCALES else '<'} LOW < HIGH, "
                                f"got {ab!r}")
        if kind == "normal" and not (a > 0 and b > 0):
            raise _fail(source, f"[factors] {name}: normal = [MEAN, SD] needs MEAN > 0 and SD > 0, got {ab!r}")
        return Distribution(kind, a, b)
    values = spec if isinstance(spec, list) else [spec]
    if not values:
        raise _fail(source, f"[factors] {name} is an empty list; give at least one value or leave it out")
    out = tuple(_value(source, name, v) for v in values)
    if len(set(out)) != len(out):
        raise _fail(source, f"[factors] {name} lists a value twice: {list(values)!r}")
    return out


def parse_campaign(data: dict, source: str = "<campaign>") -> Campaign:
    """A :class:`Campaign` from a parsed TOML mapping; every problem is a :class:`CampaignFileError`."""
    unknown = set(data) - {"campaign", "factors"}
    if unknown:
        raise _fail(source, f"unknown table(s) {sorted(unknown)}; a campaign file has [campaign] and [factors]")
    head, factors = data.get("campaign"), data.get("factors")
    if not isinstance(head, dict) or not isinstance(factors, dict):
        raise _fail(source, "a campaign file needs a [campaign] table (name, duration) and a [factors] table")
    bad = set(head) - set(CAMPAIGN_KEYS)
    if bad:
        raise _fail(source, f"[campaign] has unknown key(s) {sorted(bad)}; the keys are {', '.join(CAMPAIGN_KEYS)}")
    name = head.get("name")
    if not isinstance(name, str) or not name.strip():
        raise _fail(source, "[campaign] name: give the campaign a name (a string)")
    duration = head.get("duration")
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not math.isfinite(duration) or duration <= 0:
        raise _fail(source, f"[campaign] duration = {duration!r}: give the simulated seconds per flight, a number > 0")
    metrics = head.get("metrics", list(METRICS))
    if not isinstance(metrics, list) or not metrics or not all(isinstance(m, str) for m in metrics):
        raise _fail(source, f"[campaign] metrics: a list of names from {', '.join(METRICS)}")
    wrong = [m for m in metrics if m not in METRICS]
    if wrong:
        raise _fail(source, f"[campaign] metrics: unknown {wrong}; choose from {', '.join(METRICS)}")
    sample_seed = head.get("sample_seed", 0)
    if isinstance(sample_seed, bool) or not isinstance(sample_seed, int) or sample_seed < 0:
        raise _fail(source, f"[campaign] sample_seed = {sample_seed!r}: a whole number >= 0")
    flights = head.get("flights")
    if flights is not None and (isinstance(flights, bool) or not isinstance(flights, int) or flights < 1):
        raise _fail(source, f"[campaign] flights = {flights!r}: a whole number >= 1 (or leave it out)")
    for f in factors:
        if f in NOT_FACTORS:
            raise _fail(source, f"[factors] {f} is not a factor: {NOT_FACTORS[f]}")
        if f not in FACTORS:
            raise _fail(source, f"[factors] unknown factor {f!r}; the factors are {', '.join(FACTORS)}")
    if "controller" not in factors:
        raise _fail(source, f"[factors] controller: name the controller(s) to fly, from {', '.join(CONTROLLER_NAMES)}")
    grid: dict[str, tuple] = {}
    drawn: dict[str, Distribution] = {}
    for f in FACTORS:
        parsed = _factor(source, f, factors.get(f, DEFAULTS.get(f)))
        (drawn if isinstance(parsed, Distribution) else grid)[f] = parsed
    dist = grid.get("disturbance_scale", (None,))
    if "calm" in grid["scenario"] and ("disturbance_scale" in drawn or dist != (1.0,)):
        raise _fail(source, "[factors] disturbance_scale scales the paper scenario's a(t), and scenario \"calm\" has "
                            "none; fly scenario = \"paper\" with disturbance_scale = 0.0 for a calm day")
    camp = Campaign(name.strip(), float(duration), tuple(metrics), grid, drawn, sample_seed, flights, source)
    n = math.prod(len(v) for v in grid.values())
    if flights is not None and flights != n:
        sizes = " x ".join(f"{len(v)} {k}" for k, v in grid.items() if len(v) > 1) or "1"
        raise _fail(source, f"the factors make {n} flights ({sizes}) but [campaign] flights = {flights}; "
                            f"change the factors or the number")
    return camp


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file (TOML)."""
    p = Path(path)
    try:
        text = p.read_bytes().decode()
    except UnicodeDecodeError:
        raise CampaignFileError(f"campaign file {p}: not a text file") from None
    except OSError as exc:
        raise CampaignFileError(f"cannot read campaign file {p}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignFileError(f"campaign file {p}: not valid TOML ({exc})") from None
    return parse_campaign(data, str(p))
