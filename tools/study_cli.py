"""``uav-study``: how well the learners find the game of the plant they fly (in process, seeded).

- ``plants``: off-nominal plants (paper and rigid models; inertia x0.7 and x1.3 with rotational drag
  x5; mass x1.3; motor lag 0.05 s) x seeds, for the model-free and the nominal-estimate learner:
  P, K against the GARE of the plant flown (derived from its file; for the rigid body the
  linearisation identified from the flight's truth), and the nominal model's distance from it.
- ``estimators``: least squares and instrumental variables on the same windows (flights that only
  collect, so both see the same data).
- ``noise``: the model-free learner's error against the size of the estimator errors (a preset's
  σ scaled), with the outcome (learned, or refused because the data did not determine the game).

Every flight is the in-process harness (the same code path and numbers as ``uav-learn``); JSON out,
a Markdown table on stdout, and for ``noise`` a PNG.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from controller.learning.learner import ModelFreeSettings
from tools.cli_errors import INPUT_ERRORS, check_writable, count, fail

#: name -> (model, inertia scale, rotational drag scale, mass scale, motor time constant or None)
PLANTS = {
    "paper J x0.7, K_th x5": ("paper", 0.7, 5.0, 1.0, None),
    "paper J x1.3, K_th x5": ("paper", 1.3, 5.0, 1.0, None),
    "paper m x1.3": ("paper", 1.0, 1.0, 1.3, None),
    "rigid J x0.7, K_th x5": ("rigid", 0.7, 5.0, 1.0, None),
    "rigid J x1.3, K_th x5": ("rigid", 1.3, 5.0, 1.0, None),
    "rigid m x1.3": ("rigid", 1.0, 1.0, 1.3, None),
    "rigid motor lag 0.05 s": ("rigid", 1.0, 1.0, 1.0, 0.05),
}


def make_plant(nominal, inertia: float, rot_drag: float, mass: float, lag: float | None):  # noqa: ANN001, ANN201
    import numpy as np

    b = nominal.body
    body = dataclasses.replace(b, mass=b.mass * mass, inertia=tuple(np.array(b.inertia) * inertia),
                               drag_rotational=tuple(np.array(b.drag_rotational) * rot_drag))
    rotors = nominal.rotors if lag is None else dataclasses.replace(nominal.rotors, time_constant=lag)
    return dataclasses.replace(nominal, body=body, rotors=rotors, name="study-plant")


@dataclass(frozen=True)
class Case:
    """One study flight: the plant (a key of :data:`PLANTS`), the learner and its model-free settings,
    the seed (exploration and sensors), the scenario and its length [s], the sensors (preset or file,
    their σ scaled by ``sensor_scale``) and the velocity the controller flies on."""

    plant: str
    v_estimate: str = "model-free"
    seed: int = 0
    scenario: str = "calm"
    duration: float = 150.0
    sensors: str = "none"
    sensor_scale: float = 1.0
    velocity_bandwidth: float | None = None
    model_free: ModelFreeSettings = field(default_factory=ModelFreeSettings)


def fly_case(case: Case) -> dict:
    """One flight; the row of the study (runs in a worker process)."""
    from controller.games import NominalModel
    from controller.gare import relative_error, solve_gare
    from controller.learning.learner import LearnerConfig
    from controller.reference import FigureEight
    from controller.tracking import ControllerConfig, GameTheoreticController
    from sitl_sim.sensors import load_sensors
    from sitl_sim.vehicle import load_vehicle
    from tools.ground_truth import flown_games
    from tools.harness import fly

    model, inertia, drag, mass, lag = PLANTS[case.plant]
    nominal = load_vehicle()
    veh = make_plant(nominal, inertia, drag, mass, lag)
    sm = load_sensors(case.sensors)
    if case.sensor_scale != 1.0:
        sm = dataclasses.replace(sm, **{f.name: getattr(sm, f.name) * case.sensor_scale for f in dataclasses.fields(sm)
                                        if f.name in ("rate_white", "rate_bias", "attitude_white", "attitude_drift",
                                                      "velocity_white", "velocity_gm", "position_white")})
    cfg = ControllerConfig(seed=case.seed, thrust_max=veh.thrust_max, torque_max=tuple(veh.torque_max),
                           learner=LearnerConfig(v_estimate=case.v_estimate, model_free=case.model_free))
    ctrl = GameTheoreticController(NominalModel.from_vehicle(nominal), FigureEight(), cfg)
    log = fly(ctrl, model=model, scenario=case.scenario, duration=case.duration, vehicle=veh, sensors=sm,
              sensor_seed=case.seed, velocity_bandwidth=case.velocity_bandwidth)
    # the rigid body's truth: the linear part of its identified dynamics (the known Euler-angle products
    # fitted beside the attitude game, whatever the learner does), i.e. its linearisation at hover
    truth = flown_games(veh, nominal) if model == "paper" else \
        tuple(i.game for i in log.identified_games(veh, nominal, attitude_terms="euler-exact"))
    mf = case.model_free
    row = {"plant": case.plant, "model": model, "v_estimate": case.v_estimate, "seed": case.seed,
           "scenario": case.scenario, "sensors": case.sensors, "sensor_scale": case.sensor_scale,
           "explore_boost": mf.explore_boost, "velocity_bandwidth": case.velocity_bandwidth, "estimator": mf.estimator,
           "bridge_lost": mf.bridge_lost, "J1": log.metrics.J1, "J2": log.metrics.J2,
           "rms_pos_after_10s": log.metrics.rms_pos_after_10s}
    derived = flown_games(veh, nominal)  # the same from the vehicle file (the rigid body: its first order)
    for i, lr in enumerate(ctrl.learners):
        sol, nom = solve_gare(truth[i]), solve_gare(ctrl.games[i])
        it = lr.history[-1] if lr.history else None
        row[lr.name] = {
            "status": lr.status.name.lower(), "reason": lr.describe(),
            "P_error": relative_error(it.P(ctrl.bases), sol.P) if it else None,
            "P_error_vs_derived": relative_error(it.P(ctrl.bases), solve_gare(derived[i]).P) if it else None,
            "K_error": relative_error(it.K, sol.K) if it else None,
            "nominal_P_error": relative_error(nom.P, sol.P),
            "switched_at_s": float(log.t[log.learned[:, i].argmax()]) if log.learned[:, i].any() else None,
            "input_lag_s": ctrl.lags[i].tau if getattr(ctrl, "lags", None) else None,  # the actuator lag it found
        }
    return row


def estimators_case(plant_name: str, seed: int, duration: float, sensors: str, bridge_lost: bool = False) -> dict:
    """One flight that only collects (the behaviour policy throughout, the exploration never stops),
    then both estimators on the same windows of each game: P against the flown plant's GARE."""
    from controller.games import NominalModel
    from controller.gare import relative_error, solve_gare
    from controller.learning.learner import LearnerConfig
    from controller.reference import FigureEight
    from controller.tracking import ControllerConfig, GameTheoreticController
    from sitl_sim.sensors import load_sensors
    from sitl_sim.vehicle import load_vehicle
    from tools.ground_truth import flown_games
    from tools.harness import fly

    model, inertia, drag, mass, lag = PLANTS[plant_name]
    nominal = load_vehicle()
    veh = make_plant(nominal, inertia, drag, mass, lag)
    # collect only; "iv" keeps what both need
    mf = ModelFreeSettings(estimator="iv", min_windows=10**9, bridge_lost=bridge_lost)
    cfg = ControllerConfig(seed=seed, thrust_max=veh.thrust_max, torque_max=tuple(veh.torque_max),
                           learner=LearnerConfig(v_estimate="model-free", model_free=mf))
    ctrl = GameTheoreticController(NominalModel.from_vehicle(nominal), FigureEight(), cfg)
    log = fly(ctrl, model=model, scenario="calm", duration=duration, vehicle=veh, sensors=load_sensors(sensors),
              sensor_seed=seed)
    truth = flown_games(veh, nominal) if model == "paper" else tuple(i.game for i in log.identified_games(veh, nominal))
    row = {"plant": plant_name, "seed": seed, "duration": duration, "sensors": sensors, "bridge_lost": bridge_lost}
    for i, lr in enumerate(ctrl.learners):
        sol = solve_gare(truth[i])
        row[lr.name] = {"windows": lr.windows}
        for est in ("ls", "iv"):
            settings = dataclasses.replace(mf, estimator=est, min_windows=200, max_uncertainty=1.0, max_retries=0)
            lr.learn_again(dataclasses.replace(lr.cfg, model_free=settings))
            lr.run_to_completion()
            it = lr.history[-1]
            row[lr.name][est] = {"status": lr.status.name.lower(), "P_error": relative_error(it.P(ctrl.bases), sol.P),
                                 "K_error": relative_error(it.K, sol.K)}
    return row


def fly_policy(plant_name: str, which: str, ff: bool, scenario: str, duration: float) -> dict:
    """Fly fixed game gains (no learning) on a plant: the nominal model's GARE gains, or the GARE
    gains of the plant flown (what the model-free learner learns); with or without feedforward and
    compensation. Does learning the true plant pay?"""
    from controller.factory import make_controller
    from controller.games import NominalModel
    from controller.gare import solve_gare
    from sitl_sim.vehicle import load_vehicle
    from tools.ground_truth import flown_games
    from tools.harness import fly

    model, inertia, drag, mass, lag = PLANTS[plant_name]
    nominal = load_vehicle()
    veh = make_plant(nominal, inertia, drag, mass, lag)
    nm = NominalModel.from_vehicle(nominal)
    name = "r3f2-irl-ff" if ff else "r3f2-irl"
    if which == "nominal GARE":
        from controller.games import attitude_game, position_game

        gains = tuple(solve_gare(g).K for g in (position_game(nm), attitude_game(nm)))
    else:
        gains = tuple(solve_gare(g).K for g in flown_games(veh, nominal))
    ctrl = make_controller(name, nm, thrust_max=veh.thrust_max, torque_max=tuple(veh.torque_max), learn=False,
                           gains=gains)
    log = fly(ctrl, model=model, scenario=scenario, duration=duration, vehicle=veh)
    m = log.metrics
    return {"plant": plant_name, "gains": which, "ff": ff, "J1": m.J1, "J2": m.J2,
            "rms_pos_after_10s": m.rms_pos_after_10s, "max_pos_after_10s": m.max_pos_after_10s,
            "rms_yaw_after_10s": m.rms_yaw_after_10s}


def _pct(x) -> str:  # noqa: ANN001
    return "-" if x is None else f"{100 * x:.3f} %"


def plants_table(rows: list[dict]) -> str:
    out = ["| plant | learner | seeds learned | P error, worst (median) | K error, worst | nominal GARE's P error | switch [s] |",
           "|---|---|---|---|---|---|---|"]
    keys = sorted({(r["plant"], r["v_estimate"]) for r in rows}, key=lambda k: (list(PLANTS).index(k[0]), k[1]))
    for plant, v in keys:
        rs = [r for r in rows if r["plant"] == plant and r["v_estimate"] == v]
        for g in ("position", "attitude"):
            P = [r[g]["P_error"] for r in rs if r[g]["status"] == "learned"]
            K = [r[g]["K_error"] for r in rs if r[g]["status"] == "learned"]
            sw = [r[g]["switched_at_s"] for r in rs if r[g]["switched_at_s"] is not None]
            med = sorted(P)[len(P) // 2] if P else None
            out.append(f"| {plant} ({g[:3]}) | {v} | {len(P)}/{len(rs)} | {_pct(max(P) if P else None)} ({_pct(med)}) | "
                       f"{_pct(max(K) if K else None)} | {_pct(rs[0][g]['nominal_P_error'])} | "
                       f"{(f'{min(sw):.0f}-{max(sw):.0f}' if sw else '-')} |")
    return "\n".join(out)


def noise_plot(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, g in zip(axes, ("position", "attitude")):
        for r in rows:
            d = r[g]
            x = r["sensor_scale"]
            if d["status"] == "learned":
                ax.semilogy(x, max(d["P_error"], 1e-6), "o", color="tab:blue", ms=5)
            else:
                ax.semilogy(x, 1e-6 if d["P_error"] is None else max(d["P_error"], 1e-6), "x", color="tab:red", ms=7)
        ax.axhline(0.02, color="k", ls="--", lw=0.8)
        ax.set_title(f"{g} game")
        ax.set_xlabel(f"estimator errors, x {rows[0]['sensors']}")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("‖P - P*‖/‖P*‖ (P* of the plant flown)")
    axes[0].plot([], [], "o", color="tab:blue", label="learned and flown")
    axes[0].plot([], [], "x", color="tab:red", label="not flown (data did not determine it)")
    axes[0].plot([], [], "k--", lw=0.8, label="2 %")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"model-free learner vs estimator errors: {rows[0]['plant']}, {rows[0]['scenario']} scenario")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-study", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("plants", help="off-nominal plants x seeds, both learners")
    a.add_argument("--seeds", type=count, default=5, help="seeds 0..N-1 (default 5)")
    a.add_argument("--scenario", choices=("paper", "calm"), default="calm")
    a.add_argument("--duration", type=float, default=150.0)
    a.add_argument("--learners", default="model-free,nominal")
    a.add_argument("--attitude-terms", choices=("auto", "none", "euler-exact", "euler-rigid"), default="auto",
                   help="known signals of the rigid body's Euler-angle nonlinearity, learned as nuisances by the "
                        "model-free attitude game (default auto, the learner's: taken where the data ask for them)")
    c = sub.add_parser("policies", help="the nominal model's GARE gains vs the flown plant's, flown on off-nominal plants")
    c.add_argument("--scenario", choices=("paper", "calm"), default="paper")
    c.add_argument("--duration", type=float, default=150.0)
    b = sub.add_parser("noise", help="the model-free learner against the size of the estimator errors")
    b.add_argument("--preset", default="ekf-typical")
    b.add_argument("--scales", default="0,0.1,0.25,0.5,1,2")
    b.add_argument("--seeds", type=count, default=3)
    b.add_argument("--plant", default="paper J x1.3, K_th x5", choices=list(PLANTS))
    b.add_argument("--duration", type=float, default=150.0)
    b.add_argument("--png", metavar="FILE", default="out/study/error_vs_noise.png")
    b.add_argument("--explore-boost", type=float, default=1.0, metavar="X",
                   help="multiply a game's exploration by X each time the halves of its data disagree (up to x4; "
                        "default 1: off)")
    b.add_argument("--max-uncertainty", type=float, metavar="F",
                   help="validation: P from either half of the data within this fraction of P (default 0.02)")
    b.add_argument("--max-retries", type=int, metavar="N",
                   help="collect half as much again this often while the halves disagree (default 3)")
    b.add_argument("--velocity-bandwidth", type=float, metavar="RAD_S",
                   help="fly on the estimator's velocity made consistent with its position below RAD_S, as uav-ctl "
                        "--velocity-bandwidth (default: as sent)")
    e = sub.add_parser("estimators", help="least squares and instrumental variables on the same windows of flights "
                                          "that only collect")
    e.add_argument("--plant", default="paper J x1.3, K_th x5", choices=list(PLANTS))
    e.add_argument("--sensors", default="ekf-typical", help="preset or TOML file (default ekf-typical)")
    e.add_argument("--seeds", type=count, default=2)
    e.add_argument("--duration", type=float, default=600.0)
    for s in (b, e):
        s.add_argument("--bridge-lost", action="store_true",
                       help="integrate a window over one lost sample instead of dropping it (default: dropped)")
    for s in (a, b):
        s.add_argument("--estimator", choices=("ls", "iv", "iv-position"), default="ls",
                       help="the model-free learner's estimator: least squares, instrumental variables from the "
                            "exploration and the reference, or IV for the position game only (default ls)")
    for s in (a, b, c, e):
        s.add_argument("--json", metavar="FILE")
        s.add_argument("--jobs", type=count, default=os.cpu_count() or 1)
    args = p.parse_args(argv)
    try:
        if args.json:
            check_writable(args.json, "--json", make_dirs=True)
        if args.cmd in ("noise", "estimators"):
            from sitl_sim.sensors import load_sensors

            load_sensors(args.preset if args.cmd == "noise" else args.sensors)
        if args.cmd == "noise":
            scales = [float(x) for x in args.scales.split(",")]
    except INPUT_ERRORS as exc:
        return fail("uav-study", exc)
    fn = fly_case
    if args.cmd == "plants":
        mf = ModelFreeSettings(estimator=args.estimator, attitude_terms=args.attitude_terms)
        jobs = [(Case(pl, v.strip(), s, args.scenario, args.duration, model_free=mf),)
                for pl in PLANTS for v in args.learners.split(",") for s in range(args.seeds)]
    elif args.cmd == "estimators":
        fn = estimators_case
        jobs = [(args.plant, s, args.duration, args.sensors, args.bridge_lost) for s in range(args.seeds)]
    elif args.cmd == "policies":
        fn = fly_policy
        jobs = [(pl, w, ff, args.scenario, args.duration) for pl in ("paper J x1.3, K_th x5", "paper m x1.3",
                                                                       "rigid J x1.3, K_th x5")
                for ff in (False, True) for w in ("nominal GARE", "flown plant's GARE")]
    else:
        limits = {k: v for k, v in (("max_uncertainty", args.max_uncertainty), ("max_retries", args.max_retries))
                  if v is not None}
        mf = ModelFreeSettings(explore_boost=args.explore_boost, estimator=args.estimator, bridge_lost=args.bridge_lost,
                               **limits)
        jobs = [(Case(args.plant, "model-free", s, "calm", args.duration, args.preset, x, args.velocity_bandwidth, mf),)
                for x in scales for s in range(args.seeds)]
    rows = []
    tty = sys.stderr.isatty()  # a log file gets a line per flight, not carriage returns
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        try:
            for k, row in enumerate(pool.map(fn, *zip(*jobs)), 1):
                rows.append(row)
                print(f"{chr(13) if tty else ''}uav-study: {k}/{len(jobs)} flights", end="" if tty else "\n",
                      file=sys.stderr, flush=True)
        except ValueError as exc:  # what a flight's data cannot give (too short a flight): said in one line
            print(file=sys.stderr)
            return fail("uav-study", f"{args.cmd}: {exc} (--duration {args.duration:g} s; fly longer)")
    if tty:
        print(file=sys.stderr)
    if args.cmd == "plants":
        print(plants_table(rows))
    elif args.cmd == "estimators":
        print(f"{args.plant}, {args.sensors}, {args.duration:g} s, the same windows for both; P error vs the flown plant's GARE")
        print("| seed | game | windows | least squares | instrumental variables |")
        print("|---|---|---|---|---|")
        for r in rows:
            for g in ("position", "attitude"):
                x = r[g]
                print(f"| {r['seed']} | {g} | {x['windows']} | {_pct(x['ls']['P_error'])} ({x['ls']['status']}) | "
                      f"{_pct(x['iv']['P_error'])} ({x['iv']['status']}) |")
    elif args.cmd == "policies":
        print("| plant | gains | ff + comp. | J̄₁ | J̄₂ | RMS pos > 10 s [m] | max pos > 10 s [m] | RMS yaw > 10 s [rad] |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['plant']} | {r['gains']} | {'yes' if r['ff'] else 'no'} | {r['J1']:.3f} | {r['J2']:.4f} | "
                  f"{r['rms_pos_after_10s']:.3f} | {r['max_pos_after_10s']:.3f} | {r['rms_yaw_after_10s']:.4f} |")
    else:
        for r in rows:
            print(f"x{r['sensor_scale']:<5g} seed {r['seed']}: " + "  ".join(
                f"{g[:3]} {r[g]['status']:<12s} P {_pct(r[g]['P_error'])}" for g in ("position", "attitude")))
        print(f"uav-study: {noise_plot(rows, Path(args.png))}", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps({"study": args.cmd, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
