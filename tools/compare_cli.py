"""``uav-compare``: one in-process flight of each controller on the same scenario, side by side
with the paper's Table 2 (SPEC §3, §7).

Controllers: ``r3f2-irl`` (the paper's method), ``gd-rl`` (normalised gradient descent on the same
regression), ``ls-irl`` (batch least squares), ``gare-hinf`` (the exact model-based game gains),
``pid`` (PX4-style cascade), and the variants ``r3f2-irl-ff`` / ``gare-hinf-ff`` (reference
feedforward + compensation of the disturbance estimated from telemetry).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from controller.factory import CONTROLLERS
from tools.cli_errors import INPUT_ERRORS, check_writable, count, fail, positive
from tools.flight_case import LEARNING, MF, PAPER, FlightCase, fly_case, known

PAPER_TABLE2 = {"gd-rl": {"J1": 10.20, "J2": 0.0576}, "r3f2-irl": {"J1": 7.6775, "J2": 0.0582}}


def run_one(name: str, duration: float, seed: int, mass_scale: float = 1.0, inertia_scale: float = 1.0,
            vehicle_file: str | None = None, sensors: str = "none", scenario: str = "paper") -> dict:
    """Fly one controller; returns its row (runs in a worker process). P and K errors are against the
    GARE of the plant flown (tools.ground_truth, evaluation only) and against the nominal model's
    (the flight is :func:`tools.flight_case.fly_case`, as uav-campaign's)."""
    case = FlightCase(name, duration, seed, mass_scale=mass_scale, inertia_scale=inertia_scale,
                      sensors=sensors, vehicle_file=vehicle_file, scenario=scenario)
    return fly_case(case).row


def _fmt(v, spec: str) -> str:  # noqa: ANN001
    return format(v, spec) if isinstance(v, (int, float)) and v is not None else "-"


def _learned(game: str, g: dict) -> str:
    at = "" if g["switched_at_s"] is None else f" @{g['switched_at_s']:.0f}s"
    return f"{game[:3]}: {g['status']} ({g['iterations']}, {_fmt(g['P_error'], '.2%')}{at})"


def print_table(rows: list[dict], out=sys.stdout) -> None:  # noqa: ANN001
    head = (f"{'controller':14s} {'J1':>7s} {'J2':>7s} {'paper J1':>8s} {'paper J2':>8s} {'RMS pos':>8s} "
            f"{'RMS>10s':>8s} {'max>10s':>8s} {'RMS yaw':>8s} {'µs/tick':>8s}  learned (iterations, P error vs the "
            f"GARE of the plant flown, switch time)")
    print(head, file=out)
    print("-" * len(head), file=out)
    for r in rows:
        # the paper's rows are its nominal-estimate learner's
        paper = PAPER_TABLE2.get(r["name"].removesuffix(PAPER), {}) if r["name"].endswith(PAPER) else {}
        learned = ""
        if "position" in r:
            learned = "  ".join(_learned(g, r[g]) for g in ("position", "attitude"))
        print(f"{r['name']:14s} {r['J1']:7.3f} {r['J2']:7.4f} {_fmt(paper.get('J1'), '8.3f'):>8s} "
              f"{_fmt(paper.get('J2'), '8.4f'):>8s} {r['rms_pos']:8.3f} {r['rms_pos_after_10s']:8.4f} "
              f"{r['max_pos_after_10s']:8.3f} {r['rms_yaw']:8.4f} {r['compute_per_tick_us']:8.1f}  {learned}", file=out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-compare", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", choices=("paper", "calm"), default="paper",
                   help="paper (SPEC §3), or calm: the same flight without its disturbance windows")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help=f"comma list (default: {','.join(CONTROLLERS)})")
    p.add_argument("--duration", type=positive, default=150.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robustness", action="store_true",
                   help="also fly r3f2-irl-ff, its model-free twin and gare-hinf with mass and inertia ±30 %%")
    p.add_argument("--v-estimate", choices=("nominal", "model-free", "both"), default="both",
                   help="learner of the learning controllers (both, the default: a row each, NAME/mf model-free and "
                        "NAME/paper the paper's nominal estimate)")
    p.add_argument("--sensors", default="none", metavar="PRESET|FILE", help="estimator errors (default none)")
    p.add_argument("--vehicle", metavar="FILE", help="nominal vehicle file (default: the paper's)")
    p.add_argument("--jobs", type=count, default=os.cpu_count() or 1)
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    bad = [n for n in names if not known(n, CONTROLLERS)]
    if bad or not names:
        p.error(f"unknown controller(s) {bad}; choose from {', '.join(CONTROLLERS)} (a learning one with /mf or "
                f"/paper for one learner)")
    expanded = []
    for n in names:
        learning = n in LEARNING
        if learning and args.v_estimate in ("nominal", "both"):
            expanded.append(n + PAPER)
        if learning and args.v_estimate in ("model-free", "both"):
            expanded.append(n + MF)
        if not learning:
            expanded.append(n)
    names = expanded
    try:  # the workers load the vehicle file again: a bad one is said here, once
        from sitl_sim.vehicle import load_vehicle

        load_vehicle(args.vehicle)
        from sitl_sim.sensors import load_sensors

        load_sensors(args.sensors)
        if args.json:
            check_writable(args.json, "--json")
    except INPUT_ERRORS as exc:
        return fail("uav-compare", exc)
    jobs = [(n, 1.0, 1.0) for n in names]
    if args.robustness:
        jobs += [(n, s, s) for n in ("r3f2-irl-ff" + PAPER, "r3f2-irl-ff" + MF, "gare-hinf") for s in (0.7, 1.3)]
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futs = {pool.submit(run_one, n, args.duration, args.seed, ms, js, args.vehicle, args.sensors, args.scenario): (n, ms)
                for n, ms, js in jobs}
        for k, fut in enumerate(as_completed(futs), 1):
            n, ms = futs[fut]
            rows.append(fut.result())
            print(f"uav-compare: [{k}/{len(jobs)}] {n}{'' if ms == 1.0 else f' (mass, inertia x{ms})'} flown",
                  file=sys.stderr, flush=True)
    order = {(n, ms): i for i, (n, ms, _) in enumerate(jobs)}
    rows.sort(key=lambda r: order[(r["name"], r["mass_scale"])])
    nominal_rows = [r for r in rows if r["mass_scale"] == 1.0]
    print(f"\n{args.scenario} scenario, {args.duration:g} s, seed {args.seed} (J̄ without the -η²‖v‖² term, SPEC §7)\n")
    print_table(nominal_rows)
    robust = [r for r in rows if r["mass_scale"] != 1.0]
    if robust:
        print("\nrobustness: plant mass and inertia scaled, controller keeps the nominal vehicle file\n")
        print_table([dict(r, name=f"{r['name']} x{r['mass_scale']:g}") for r in robust])
    if args.json:
        Path(args.json).write_text(json.dumps({"scenario": args.scenario, "duration": args.duration, "seed": args.seed,
                                               "paper_table2": PAPER_TABLE2, "controllers": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
