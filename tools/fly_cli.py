"""``uav-fly``: the whole flight as two OS processes — ``uav-sitl`` and ``uav-ctl`` on free loopback
ports — then the summary beside the paper's Table 2."""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sitl_sim.link import free_udp_port

from controller.factory import CONTROLLERS
from controller.reference import make_trajectory
from sitl_sim.sensors import load_sensors
from sitl_sim.vehicle import load_vehicle
from tools.cli_errors import INPUT_ERRORS, check_writable, fail, positive
from tools.compare_cli import PAPER_TABLE2
from tools.programs import program
from tools.learner_file import PRESETS as LEARNER_PRESETS
from tools.learner_file import learner_settings



def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-fly", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", choices=("paper", "calm"), default="paper",
                   help="paper (SPEC §3), or calm: the same flight without its disturbance windows")
    p.add_argument("--model", choices=("paper", "rigid"), default="paper")
    p.add_argument("--controller", choices=CONTROLLERS, default="r3f2-irl")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", default=True, help="lockstep (default)")
    mode.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    p.add_argument("--lockstep-timeout", type=positive, default=5.0, metavar="S",
                   help="the vehicle checks every S s of wall time without a setpoint that uav-ctl still lives; it "
                        "waits for it however slow it is (a busy machine, the learner's instruments), armed in "
                        "offboard, and free-runs only before arming, after landing or once uav-ctl has ended "
                        "(default 5)")
    p.add_argument("--duration", type=positive, default=150.0)
    p.add_argument("--attitude-loop", choices=("auto", "companion", "autopilot"), default="auto")
    p.add_argument("--reference", default="paper", help="paper, hover, circle, step or a CSV file (see uav-ctl)")
    p.add_argument("--json", metavar="FILE", help="write the controller's summary here")
    p.add_argument("--plots", metavar="DIR",
                   help="also write the paper's figures here (from the flight's MCAP log; with --no-log, from an "
                        "in-process flight of the same controller)")
    p.add_argument("--log", metavar="FILE.mcap",
                   help="the flight's MCAP log (default out/logs/flight-<time>.mcap; --no-log for none)")
    p.add_argument("--no-log", action="store_true")
    p.add_argument("--zenoh-listen", metavar="ENDPOINT", help="uav-ctl's Zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--no-zenoh", action="store_true", help="no Zenoh telemetry")
    p.add_argument("--vehicle", metavar="FILE", help="the plant's vehicle file, for uav-sitl (default: the paper's)")
    p.add_argument("--nominal", metavar="FILE", help="the vehicle file uav-ctl believes (default: --vehicle)")
    p.add_argument("--v-estimate", choices=("nominal", "model-free"), help="uav-ctl's learner (default model-free; nominal: the paper's, as --learner paper)")
    p.add_argument("--learner", metavar="PRESET|FILE",
                   help=f"uav-ctl's learning settings: a preset ({', '.join(LEARNER_PRESETS)}) or a TOML file (default "
                        "model-free; paper: the paper's nominal estimate)")
    p.add_argument("--sensors", default="none", metavar="PRESET|FILE", help="uav-sitl's estimator errors (default none)")
    p.add_argument("--seed", type=int, default=0, help="exploration and sensor seed (default 0)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    log_path = None if args.no_log else (args.log or time.strftime("out/logs/flight-%Y%m%d-%H%M%S.mcap"))
    try:  # what uav-ctl would refuse, refused here: one line from uav-fly, no processes started
        make_trajectory(args.reference)
        plant = load_vehicle(args.vehicle)
        nominal = load_vehicle(args.nominal or args.vehicle)
        load_sensors(args.sensors)
        learner_settings(args.learner, args.v_estimate)
        for path, option in ((args.json, "--json"), (log_path, "--log")):
            if path:
                check_writable(path, option, make_dirs=option == "--log")
    except INPUT_ERRORS as exc:
        return fail("uav-fly", exc)
    vport, cport = free_udp_port(), free_udp_port()
    wall0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        ctl_json = Path(args.json) if args.json else Path(tmp) / "ctl.json"
        sitl_json = Path(tmp) / "sitl.json"
        sitl = program("uav-sitl") + ["--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                                   "--model", args.model, "--scenario", args.scenario,
                                   # the vehicle outlives the flight by 30 s: after the companion's last setpoint
                                   # it free-runs at clock pace, and the companion still lands, disarms and closes
                                   # its log (seconds on a loaded machine); uav-fly stops it as soon as uav-ctl ends
                                   "--duration", f"{args.duration + 30:g}", "--summary-json", str(sitl_json), "--quiet",
                                   "--allow-sysid", "245", "--allow-compid", "191",  # only our uav-ctl commands it
                                   "--sensors", args.sensors, "--sensor-seed", str(args.seed),
                                   *(["--vehicle", args.vehicle] if args.vehicle else [])]
        lockstep = [] if args.realtime else [
            "--lockstep", "--lockstep-timeout", f"{args.lockstep_timeout:g}",
            # with a log, its writer process needs the spare core the vehicle's busy-poll would take
            *(["--lockstep-spin", "0"] if log_path else [])]
        # --heartbeat-timeout: uav-fly started the vehicle and watches it (it says so if it dies), so the
        # companion waits as long as a first start takes (numba compiles the kernels on a fresh install)
        ctl = program("uav-ctl") + ["--connect", f"udpin:127.0.0.1:{cport}", "--duration", f"{args.duration:g}",
                                 "--heartbeat-timeout", "120",
                                 "--controller", args.controller, "--attitude-loop", args.attitude_loop,
                                 "--reference", args.reference, *(["--log", log_path] if log_path else []),
                                 *(["--v-estimate", args.v_estimate] if args.v_estimate else []),
                                 *(["--learner", args.learner] if args.learner else []), "--seed", str(args.seed),
                                 *(["--vehicle", args.nominal or args.vehicle] if (args.nominal or args.vehicle) else []),
                                 *(["--no-zenoh"] if args.no_zenoh else []),
                                 *(["--zenoh-listen", args.zenoh_listen] if args.zenoh_listen else []),
                                 "--json", str(ctl_json)] + (["--quiet"] if args.quiet else [])
        # uav-ctl first: the vehicle in lockstep waits for it while it lives (--companion-pid), however busy
        # the machine; uav-ctl waits for the vehicle's heartbeat
        ctl_proc = subprocess.Popen(ctl)
        try:
            procs = [subprocess.Popen(sitl + lockstep + ([] if args.realtime else ["--companion-pid", str(ctl_proc.pid)])),
                     ctl_proc]
        except OSError:
            ctl_proc.kill()
            ctl_proc.wait()
            raise
        code = 0
        try:
            while procs[1].poll() is None:
                if procs[0].poll() is not None:
                    why = _sitl_exit(sitl_json)
                    fail("uav-fly", f"uav-sitl ended first (status {procs[0].returncode}{why}), before the "
                         "controller finished; its message is above")
                    code = 1
                    break
                time.sleep(0.05)
            if not code and procs[1].returncode:
                code = fail("uav-fly", f"uav-ctl ended first, with status {procs[1].returncode}; its message is above",
                            max(procs[1].returncode, 1))
        except KeyboardInterrupt:
            print("uav-fly: interrupted; stopping both processes", file=sys.stderr)
            code = 130
        finally:
            for proc in reversed(procs):
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT if proc is procs[1] else signal.SIGTERM)
            for proc in procs:
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        wall = time.monotonic() - wall0
        summary = json.loads(ctl_json.read_text()) if ctl_json.exists() else {}
        if summary and sitl_json.exists():  # the vehicle's side: lockstep steps it waited out, free steps
            s = json.loads(sitl_json.read_text())
            summary["sitl"] = {k: s[k] for k in ("steps", "lockstep_timeouts", "free_steps", "flying_free_steps", "companion_waits_s") if k in s}
    if "J1" in summary:
        paper = PAPER_TABLE2.get(args.controller, {})
        learner = _learner_text(summary)
        print(f"\nuav-fly: {args.scenario} scenario, {args.model} plant, {args.controller}{learner}, "
              f"{'real time' if args.realtime else 'lockstep'}: {summary['scenario_s']:.1f} s flown in {wall:.1f} s wall "
              f"(both processes, start-up included)")
        print(f"  J1 = {summary['J1']:.3f} (the paper's {paper.get('J1', '-')})   J2 = {summary['J2']:.4f} "
              f"(the paper's {paper.get('J2', '-')}; its Table 2, flown with its nominal learner)")
        print(f"  RMS position error {summary['rms_pos']:.3f} m, after 10 s {summary['rms_pos_after_10s']:.3f} m")
        flown = flown_errors(summary, plant, nominal)
        for g in ("position", "attitude"):
            if g in summary:
                summary[g]["error_vs_flown"] = flown.get(g)
                err = flown.get(g) or {}
                print(f"  {summary[g]['status_text']}; P {err.get('P', float('nan')):.3%}, K {err.get('K', float('nan')):.3%} "
                      f"from the GARE of the plant flown (its vehicle file; evaluation only)")
        if args.json:
            Path(args.json).write_text(json.dumps(summary, indent=1))
        if log_path:
            print(f"  log: {log_path} (open it in Foxglove; uav-replay info {log_path})")
    if args.plots:
        from tools.plot_cli import main as plot_main

        if log_path and Path(log_path).exists():
            plot_main([log_path, "--out", args.plots])  # the figures of this very flight, from its log
        else:
            plot_main(["--out", args.plots, "--controllers", args.controller, "--duration", f"{args.duration:g}"])
    return code


def _sitl_exit(path: Path) -> str:
    """': its reason' from uav-sitl's summary file (written as it exits), or '' without one."""
    try:
        return f": {json.loads(path.read_text())['exit_reason']}"
    except (OSError, ValueError, KeyError):
        return ""


def _learner_text(summary: dict) -> str:
    """' with the model-free learner' (or nominal, the paper's), from uav-ctl's summary; '' without one."""
    v = (summary.get("position") or {}).get("v_estimate")
    return {"model-free": " with the model-free learner", "nominal": " with the paper's nominal learner"}.get(v, "")


def flown_errors(summary: dict, plant, nominal) -> dict:  # noqa: ANN001 - VehicleParams
    """Learned P, K of uav-ctl's summary against the GARE of the plant flown (tools.ground_truth)."""
    import numpy as np

    from controller.gare import relative_error, solve_gare
    from tools.ground_truth import flown_games, mavlink_scales

    games = flown_games(plant, nominal, *mavlink_scales(plant, nominal))
    out = {}
    for g, game in zip(("position", "attitude"), games):
        s = summary.get(g) or {}
        if "P" in s and "K" in s:
            sol = solve_gare(game)
            out[g] = {"P": relative_error(np.array(s["P"]), sol.P), "K": relative_error(np.array(s["K"]), sol.K)}
    return out


if __name__ == "__main__":
    raise SystemExit(main())
