"""``uav-learn``: fly a scenario in process with learning on; write the learned games as JSON.

The plant is ``sitl_sim``'s, the signals are those MAVLink telemetry carries (see
:mod:`tools.harness`), and every learned P, K is compared with the exact GARE solution (SPEC §5) of
the plant actually flown: derived from its vehicle file, and identified from the flight's truth
(:mod:`tools.ground_truth`; evaluation only, never shown to the controller).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from controller.games import NominalModel
from controller.report import game_report
from controller.reference import FigureEight
from controller.tracking import ControllerConfig, GameTheoreticController
from sitl_sim.vehicle import load_vehicle
from tools.cli_errors import INPUT_ERRORS, check_writable, fail, positive
from controller.gare import relative_error, solve_gare
from sitl_sim.sensors import load_sensors
from tools.ground_truth import flown_games
from tools.harness import fly
from tools.learner_file import PRESETS as LEARNER_PRESETS
from tools.learner_file import learner_settings


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-learn", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", choices=("paper", "calm"), default="paper",
                   help="paper (SPEC §3), or calm: the same flight without its disturbance windows")
    p.add_argument("--model", choices=("paper", "rigid"), default="paper", help="plant (default paper)")
    p.add_argument("--solver", choices=("r3f2", "ls", "gd"), help="default r3f2 (or --learner's)")
    p.add_argument("--v-estimate", choices=("nominal", "model-free"),
                   help="the learner: model-free (no model: the game of the plant flown; default) or nominal (v "
                        "through the --nominal vehicle file, as the paper: --learner paper); overrides --learner's")
    p.add_argument("--learner", metavar="PRESET|FILE",
                   help=f"learning settings: a preset ({', '.join(LEARNER_PRESETS)}) or a TOML file "
                        "(docs/model-free.md; default model-free; paper: the paper's nominal estimate)")
    p.add_argument("--sensors", default="none", metavar="PRESET|FILE", help="estimator errors (default none)")
    p.add_argument("--seed", type=int, default=0, help="exploration phases (default 0)")
    p.add_argument("--duration", type=positive, default=150.0, help="simulated seconds (default 150)")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle file of the plant (default: the paper's)")
    p.add_argument("--nominal", metavar="FILE", help="vehicle file the controller believes (default: --vehicle)")
    p.add_argument("--json", metavar="FILE", help="write the learned games here")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    try:
        vehicle = load_vehicle(args.vehicle)
        nominal = load_vehicle(args.nominal) if args.nominal else vehicle
        sensors = load_sensors(args.sensors)
        learner = learner_settings(args.learner, args.v_estimate, args.solver)
        if args.json:
            check_writable(args.json, "--json")
    except INPUT_ERRORS as exc:
        return fail("uav-learn", exc)
    cfg = ControllerConfig(seed=args.seed, thrust_max=vehicle.thrust_max, torque_max=tuple(vehicle.torque_max),
                           learner=learner)
    ctrl = GameTheoreticController(NominalModel.from_vehicle(nominal), FigureEight(), cfg)

    def progress(frac: float) -> None:
        if not args.quiet:
            print(f"\ruav-learn: flying {args.scenario} ({args.model} plant, {learner.solver}) {frac:5.0%}", end="",
                  file=sys.stderr, flush=True)

    log = fly(ctrl, model=args.model, scenario=args.scenario, duration=args.duration, vehicle=vehicle, progress=progress,
              sensors=sensors, sensor_seed=args.seed)
    derived = flown_games(vehicle, nominal)
    try:
        identified = log.identified_games(vehicle, nominal)
    except ValueError as exc:  # a short flight: the derived games only
        identified, why = None, str(exc)
    report = {name: game_report(ctrl, i, derived[i]) for i, name in enumerate(("position", "attitude"))}
    for i, name in enumerate(("position", "attitude")):
        lr, r = ctrl.learners[i], report[name]
        r["nominal_vs_flown"] = {"P": relative_error(solve_gare(ctrl.games[i]).P, solve_gare(derived[i]).P)}
        if identified is None:
            r["identified"] = {"skipped": why}
            continue
        sol = solve_gare(identified[i].game)
        r["identified"] = {"fit": identified[i].fit, "P_derived_vs_identified": relative_error(solve_gare(derived[i]).P, sol.P)}
        if lr.history:
            r["error_vs_identified"] = {"P": relative_error(lr.history[-1].P(ctrl.bases), sol.P),
                                        "K": relative_error(lr.history[-1].K, sol.K)}
    report["metrics"] = log.metrics.as_dict()
    report["settings"] = {"solver": learner.solver, "v_estimate": learner.v_estimate, "learner": args.learner or "paper",
                          "sensors": args.sensors,
                          "seed": args.seed, "model": args.model, "duration": args.duration, "wall_s": log.wall_s}
    if not args.quiet:
        print(f"\ruav-learn: flew {args.duration:g} s in {log.wall_s:.2f} s wall" + " " * 30, file=sys.stderr)
        for name in ("position", "attitude"):
            r = report[name]
            err, ide = r.get("error_vs_gare", {}), r.get("error_vs_identified", {})
            nan = float("nan")
            print(f"  {r['status_text']}; P {err.get('P', nan):.3%} K {err.get('K', nan):.3%} from the GARE of the "
                  f"plant flown (identified: P {ide.get('P', nan):.3%}; the nominal model's is "
                  f"{r['nominal_vs_flown']['P']:.1%} away)", file=sys.stderr)
        m = log.metrics
        print(f"  J1 = {m.J1:.3f}  J2 = {m.J2:.4f}  RMS position error after 10 s = {m.rms_pos_after_10s:.3f} m",
              file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0 if all(report[n]["status"] == "learned" for n in ("position", "attitude")) else 1


if __name__ == "__main__":
    raise SystemExit(main())
