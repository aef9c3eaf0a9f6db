"""Scenarios: initial state, disturbance and ground plane (SPEC §3).

- ``paper``: ζ(0) = [2.5, 2.5, 0], ϑ(0) = [1, 1, 1] rad, at rest; the windowed disturbance a(t) on both
  subsystems; no ground plane (the paper starts at z = 0, tilted). The state is held frozen until the
  vehicle is first armed in OFFBOARD, so start-up time never leaks into the flight.
- ``calm``: the paper scenario without its disturbance windows (a calm day to learn in).
- ``hover``: at rest on the ground at the origin, no disturbance, ground plane on.

A disturbance/wind profile file (CSV, :class:`sitl_sim.disturbance.ProfileDisturbance`) replaces the
scenario's disturbance. Scenario time (the disturbance clock) starts when the vehicle is first armed
in OFFBOARD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from sitl_sim.disturbance import Disturbance, NoDisturbance, PaperDisturbance, ProfileDisturbance
from sitl_sim.plant import InitialState
from sitl_sim.vehicle import VehicleParams

PAPER_T_SIM = 150.0


@dataclass(frozen=True)
class Scenario:
    """What the vehicle starts from and what acts on it."""

    name: str
    initial: InitialState
    disturbance: Disturbance
    ground: bool
    frozen_until_start: bool
    t_sim: float | None  # the scenario's nominal length [s] (None: open-ended)


SCENARIOS = ("paper", "calm", "hover")


def make_scenario(name: str, vehicle: VehicleParams, disturbance_file: str | Path | None = None,
                  disturbance_scale: float = 1.0) -> Scenario:
    """Build scenario ``name``; ``disturbance_file`` (CSV) replaces its disturbance; ``disturbance_scale``
    multiplies the paper scenario's a(t) (dimensionless, >= 0)."""
    if not (math.isfinite(disturbance_scale) and disturbance_scale >= 0):
        raise ValueError(f"disturbance scale {disturbance_scale!r}: give a finite number >= 0 (1: the paper's a(t))")
    if disturbance_scale != 1.0 and (name != "paper" or disturbance_file is not None):
        raise ValueError(f"a disturbance scale applies to the paper scenario's a(t) only, not to "
                         f"{'a disturbance file' if disturbance_file is not None else f'scenario {name!r}'}")
    if name in ("paper", "calm"):
        scn = Scenario(
            name=name,
            initial=InitialState(position=(2.5, 2.5, 0.0), euler=(1.0, 1.0, 1.0)),
            disturbance=PaperDisturbance(PAPER_T_SIM, amplitude=disturbance_scale) if name == "paper" else NoDisturbance(),
            ground=False,
            frozen_until_start=True,
            t_sim=PAPER_T_SIM,
        )
    elif name == "hover":
        scn = Scenario(
            name="hover",
            initial=InitialState(),
            disturbance=NoDisturbance(),
            ground=True,
            frozen_until_start=False,
            t_sim=None,
        )
    else:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    if disturbance_file is not None:
        profile = ProfileDisturbance.from_csv(disturbance_file, drag=vehicle.body.drag_translational)
        scn = Scenario(scn.name, scn.initial, profile, scn.ground, scn.frozen_until_start, scn.t_sim)
    return scn
