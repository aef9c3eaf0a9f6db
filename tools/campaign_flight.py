"""A campaign's flight as a plain function: :class:`tools.campaign_spec.Flight` -> one result row.

The flight is :func:`tools.flight_case.fly_case` (uav-compare's, same code, same numbers); the row is
flat (one column per value) so that it goes into Parquet as is. The task the engine submits is
:func:`fly_flight`; a test or a benchmark calls it without any cluster. A flight that raises is a row
too (its ``error`` column says what happened and its metrics are empty): flying it again gives the
same error, so a re-run does not retry it.
"""

from __future__ import annotations

import time
import traceback

from tools.campaign_spec import AXIS_SCALES, Flight
from tools.flight_case import GAMES, fly_case

FACTOR_COLUMNS = ("controller", "model", "scenario", "sensors", "mass_scale", "inertia_scale", "drag_rot_scale",
                  *AXIS_SCALES, "disturbance_scale", "seed")
GAME_COLUMNS = ("status", "iterations", "P_error", "K_error", "P_error_vs_nominal", "nominal_vs_flown_P",
                "switched_at_s", "value_vs_behaviour", "reason")
TIMING_COLUMNS = ("compute_per_tick_us", "wall_s", "worker")  # depend on the machine, not on the flight


def _reasons(lr) -> str | None:  # noqa: ANN001 - a controller.learning.learner.PolicyIterationLearner
    """Why a learner refused its weights (each distinct validation failure, in order), or gave them up."""
    out = []
    for v in getattr(lr, "validations", ()):
        if not v.ok and v.reason not in out:
            out.append(v.reason)
    if getattr(lr, "revert_reason", ""):
        out.append(f"reverted: {lr.revert_reason}")
    return "; ".join(out) or None


def _worker() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "in-process"


def fly_flight(flight: Flight, metrics: tuple[str, ...]) -> dict:
    """Fly ``flight`` here; its row: id, factors, ``duration_s``, the ``metrics`` kept, per game
    (``position_*``, ``attitude_*``) the learner's status, iterations, P/K errors against the GARE of the
    plant flown and against the nominal model, switch time [s] and refusal reasons, then ``error``
    (None unless the flight raised), ``compute_per_tick_us``, ``wall_s`` [s] and ``worker``."""
    t0 = time.perf_counter()
    row: dict = {"id": flight.id, **flight.factors, "duration_s": flight.case.duration}
    row.update({m: None for m in metrics})
    for g in GAMES:
        row.update({f"{g}_{c}": None for c in GAME_COLUMNS})
    row.update(error=None, compute_per_tick_us=None)
    try:
        flown = fly_case(flight.case)
    except Exception as exc:  # noqa: BLE001 - the flight's own failure is a result
        last = traceback.extract_tb(exc.__traceback__)[-1]
        row["error"] = f"{type(exc).__name__}: {exc} ({last.filename.rsplit('/', 1)[-1]}:{last.lineno})"
    else:
        r = flown.row
        row.update({m: float(r[m]) for m in metrics})
        row["compute_per_tick_us"] = float(r["compute_per_tick_us"])
        for g, lr in zip(GAMES, getattr(flown.controller, "learners", ())):
            for c in GAME_COLUMNS[:-1]:
                v = r[g][c]
                row[f"{g}_{c}"] = v if v is None or isinstance(v, (str, int)) else float(v)
            row[f"{g}_reason"] = _reasons(lr)
    row["wall_s"] = time.perf_counter() - t0
    row["worker"] = _worker()
    return row
