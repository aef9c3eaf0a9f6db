"""``uav-ctl``: the companion process — flies the learned games against our SITL, PX4 or ArduPilot."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bridge.companion import Companion, CompanionConfig, CompanionError
from bridge.framing import load_signing_key
from bridge.link import open_link
from controller.factory import CONTROLLERS, load_gains, make_controller
from controller.games import NominalModel
from controller.reference import make_trajectory
from sitl_sim.vehicle import load_vehicle
from tools.cli_errors import INPUT_ERRORS, check_readable, check_writable, fail, fraction, non_negative, positive
from tools.learner_file import PRESETS as LEARNER_PRESETS
from tools.learner_file import learner_settings, learner_text


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav-ctl", description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="udpin:0.0.0.0:14540",
                   help="pymavlink connection string (default udpin:0.0.0.0:14540; udpout:, tcp:, serial)")
    p.add_argument("--scenario", choices=("paper",), default="paper", help="costs and learning settings of the paper")
    p.add_argument("--reference", default="paper",
                   help="paper (figure eight), hover, circle, step, or a CSV file t,x,y,z[,yaw] (default paper)")
    p.add_argument("--weights-in", metavar="FILE", help="start from these gains (JSON, per-game K, e.g. from --weights-out)")
    p.add_argument("--weights-out", metavar="FILE", help="save the learned weights at the end (JSON, per game)")
    p.add_argument("--duration", type=positive, default=150.0, help="scenario seconds to fly, then hold (default 150)")
    p.add_argument("--controller", choices=CONTROLLERS, default="r3f2-irl")
    p.add_argument("--no-learn", action="store_true", help="fly the behaviour policy only")
    p.add_argument("--v-estimate", choices=("nominal", "model-free"),
                   help="the learner: model-free (no model: learns the game of the vehicle it flies; default) or "
                        "nominal (the lumped disturbance through the vehicle file, as the paper: --learner paper); "
                        "overrides --learner's")
    p.add_argument("--learner", metavar="PRESET|FILE",
                   help=f"learning settings: a preset ({', '.join(LEARNER_PRESETS)}) or a TOML file "
                        "(docs/model-free.md; default model-free; paper: the paper's nominal estimate)")
    p.add_argument("--explore-scale", type=non_negative, default=1.0, help="scale of the exploration signal (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--attitude-loop", choices=("auto", "companion", "autopilot"), default="auto",
                   help="who closes the attitude loop (auto: the companion where the vehicle takes torque)")
    p.add_argument("--vehicle", metavar="FILE", help="nominal vehicle file (default: the paper's quadrotor)")
    p.add_argument("--sysid", type=int, default=245, help="our MAVLink system id (default 245)")
    p.add_argument("--target-sysid", type=int, help="lock onto this vehicle system id (default: the first autopilot)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 raw bytes or 64 hex digits)")
    p.add_argument("--heartbeat-timeout", type=positive, default=10.0, metavar="S",
                   help="give up after S s without an autopilot heartbeat (default 10)")
    p.add_argument("--telemetry-rate", type=positive, default=100.0, metavar="HZ",
                   help="ask the vehicle for ATTITUDE and LOCAL_POSITION_NED at HZ (SET_MESSAGE_INTERVAL, else "
                        "REQUEST_DATA_STREAM; default 100); what arrives is reported")
    p.add_argument("--log-stream", action="append", default=[], metavar="NAME[:HZ]",
                   help="also ask the vehicle for MAVLink message NAME at HZ (default 50) for the log alone, never read "
                        "by the controller: e.g. HIL_STATE_QUATERNION, PX4 SIH's ground truth, to judge its estimator "
                        "afterwards (uav-replay truth). Repeatable; needs --log")
    p.add_argument("--ready-timeout", type=positive, default=120.0, metavar="S",
                   help="wait up to S s for the vehicle to send both (an estimator origin, a GPS fix; default 120)")
    p.add_argument("--velocity-bandwidth", type=non_negative, metavar="RAD_S",
                   help="fly on the estimator's velocity made consistent with its position below RAD_S (a "
                        "complementary filter; 0: the velocity as sent). Default: 20 on PX4 and ArduPilot, whose "
                        "estimators' velocity and position disagree by tenths of a m/s; off on our SITL")
    p.add_argument("--hover-thrust", type=fraction, help="normalised hover thrust, if the vehicle has no parameter for it")
    p.add_argument("--no-resume", action="store_true", help="end the flight if a failsafe takes offboard control away")
    p.add_argument("--no-failsafe-setup", action="store_true",
                   help="leave the vehicle's failsafe parameters as they are. By default uav-ctl sets what makes the "
                        "autopilot take over if it dies (ArduPilot: its GCS failsafe on uav-ctl's heartbeat, "
                        "SYSID_MYGCS, FS_GCS_ENABLE 5 = LAND if off, FS_GCS_TIMEOUT 2 s; PX4 needs nothing), says "
                        "what it set and restores it at a clean exit (docs/reliability.md)")
    p.add_argument("--vehicle-timeout", type=positive, default=5.0, metavar="S",
                   help="end the flight after S s without anything from the vehicle (default 5; it is reported after 1 s)")
    p.add_argument("--wait-for-vehicle", action="store_true", help="never give up on a silent vehicle")
    p.add_argument("--inject-gain-fault", metavar="GAME[.AXIS]:SCALE",
                   help="failure injection: multiply GAME's (position|attitude) learned gain, or one input axis's row "
                        "of it (x|y|z, roll|pitch|yaw), by SCALE once it is validated, e.g. attitude:-1 or "
                        "position.x:-1 (exercises the in-flight watch; never for real flights)")
    p.add_argument("--json", metavar="FILE", help="write the flight summary here")
    p.add_argument("--log", metavar="FILE.mcap", help="log every frame and the controller's internals (MCAP)")
    z = p.add_argument_group("Zenoh telemetry (an embedded peer; multicast scouting off unless asked)")
    z.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="listen here (default tcp/127.0.0.1:7447; if taken, connect to it instead)")
    z.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="connect to a peer or zenohd router")
    z.add_argument("--zenoh-config", metavar="FILE", help="a zenoh json5 configuration (overrides the above)")
    z.add_argument("--zenoh-scouting", action="store_true", help="turn multicast scouting on (other machines)")
    z.add_argument("--no-zenoh", action="store_true", help="publish nothing")
    p.add_argument("--quiet", action="store_true")
    return p


def parse_log_streams(specs: list[str], log: str | None) -> tuple[tuple[str, float], ...]:
    """``--log-stream NAME[:HZ]`` options as (NAME, Hz) pairs (50 Hz unless given); errors say what to do."""
    from bridge.streams import log_stream_id

    if specs and not log:
        raise ValueError("--log-stream asks for messages that only the log keeps: give --log FILE.mcap too")
    out = []
    for spec in specs:
        name, _, hz = spec.partition(":")
        try:
            rate = float(hz) if hz else 50.0
        except ValueError:
            raise ValueError(f"--log-stream {spec}: the rate must be a number of Hz, e.g. {name}:50") from None
        if not 0 < rate <= 1000:
            raise ValueError(f"--log-stream {spec}: the rate must be in (0, 1000] Hz")
        log_stream_id(name)  # a message of the dialect, and not one the control loop asks for itself
        out.append((name.upper(), rate))
    return tuple(out)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        vehicle = load_vehicle(args.vehicle)
        key = load_signing_key(args.signing_key) if args.signing_key else None
        trajectory = make_trajectory(args.reference)
        gains = load_gains(args.weights_in) if args.weights_in else None
        learner = learner_settings(args.learner, args.v_estimate)
        log_streams = parse_log_streams(args.log_stream, args.log)
        for path, option in ((args.json, "--json"), (args.weights_out, "--weights-out"), (args.log, "--log")):
            if path:
                check_writable(path, option, make_dirs=option == "--log")
        if args.zenoh_config and not args.no_zenoh:
            check_readable(args.zenoh_config, "--zenoh-config file")
        # the link busy-polls 0.3 ms before it sleeps, with a log too: the log's writer takes the core the
        # vehicle sleeps on (uav-fly gives uav-sitl --lockstep-spin 0 with a log). 150-s lockstep flights with
        # the log, 2 cores, 2026-12-24: 3 740-4 160 ticks/s so, 3 110-3 150 with neither spinning, 2 940-3 020
        # with both (on 2026-12-22, when the hand-over to the writer still took a feeder thread, the spin on
        # both sides was slower than on neither)
        link = open_link(args.connect, sysid=args.sysid, signing_key=key, want_sysid=args.target_sysid,
                         spin=0.0003)
    except INPUT_ERRORS as exc:
        return fail("uav-ctl", exc)
    model = NominalModel.from_vehicle(vehicle)
    ctrl = make_controller(args.controller, model, trajectory, thrust_max=vehicle.thrust_max,
                           torque_max=tuple(vehicle.torque_max), seed=args.seed, learn=not args.no_learn,
                           explore_scale=args.explore_scale, gains=gains, learner=learner)
    if args.inject_gain_fault:
        from tools.fault_injection import LearnedGainFault, parse_gain_fault

        try:
            ctrl = LearnedGainFault(ctrl, *parse_gain_fault(args.inject_gain_fault))
        except ValueError as exc:
            print(f"uav-ctl: error: {exc}", file=sys.stderr)
            link.close()
            return 2
    say = None if args.quiet else (lambda text: print(f"uav-ctl: {text}", file=sys.stderr, flush=True))
    if say is not None and getattr(ctrl, "learners", ()):
        say(learner_text(learner, args.learner))
    log = None
    if args.log:
        import platform

        import pymavlink

        from bridge.mcap_log import ProcessFlightLog

        import dataclasses

        learners = getattr(ctrl, "learners", ())
        meta_learn = {"behaviour_gains": json.dumps([k.tolist() for k in ctrl.K_behaviour]) if learners else "",
                      "learner_config": json.dumps(dataclasses.asdict(learners[0].cfg)) if learners else ""}
        meta = {**meta_learn, "control_period": "0.01", "connect": args.connect, "controller": args.controller, "reference": args.reference,
                "seed": args.seed, "learn": not args.no_learn, "vehicle": vehicle.source,
                "python": platform.python_version(), "pymavlink": getattr(pymavlink, "__version__", "?"),
                "argv": " ".join(sys.argv[1:] if argv is None else argv)}
        try:
            log = ProcessFlightLog(args.log, meta, {"vehicle.toml": vehicle.to_toml().encode()})
        except OSError as exc:
            link.close()
            return fail("uav-ctl", f"cannot write log {args.log}: {exc.strerror}")
    zt = None
    if not args.no_zenoh:
        from bridge.zenoh_telemetry import DEFAULT_ENDPOINT, ZenohSettings, ZenohTelemetry

        try:
            zt = ZenohTelemetry(link.vehicle.sysid if link.vehicle else 1, ZenohSettings(
                listen=args.zenoh_listen or [DEFAULT_ENDPOINT], connect=args.zenoh_connect or [],
                config_file=args.zenoh_config, scouting=args.zenoh_scouting))
        except (RuntimeError, OSError) as exc:
            print(f"uav-ctl: error: {exc}", file=sys.stderr)
            link.close()
            return 2
    cfg = CompanionConfig(duration=args.duration, attitude_loop=args.attitude_loop,
                          heartbeat_timeout=args.heartbeat_timeout, mass=vehicle.body.mass,
                          gravity=vehicle.body.gravity, progress=say, log=log, hover_thrust=args.hover_thrust,
                          zenoh=zt, resume=not args.no_resume, failsafe_setup=not args.no_failsafe_setup,
                          telemetry_rate=args.telemetry_rate,
                          ready_timeout=args.ready_timeout, velocity_bandwidth=args.velocity_bandwidth,
                          log_streams=log_streams,
                          vehicle_lost_timeout=float("inf") if args.wait_for_vehicle else args.vehicle_timeout)
    comp = Companion(link, ctrl, cfg)
    code = 0
    summary: dict = {}
    try:
        summary = comp.run()
    except CompanionError as exc:
        print(f"uav-ctl: error: {exc}", file=sys.stderr)
        summary, code = comp.summary(), 1
    except KeyboardInterrupt:
        print(f"uav-ctl: interrupted; hold: {comp.hold_result}", file=sys.stderr)
        summary, code = comp.summary(), 130
    except Exception as exc:  # noqa: BLE001 - a controller bug must still leave a summary and a message
        print(f"uav-ctl: error: {type(exc).__name__}: {exc}; hold: {comp.hold_result}", file=sys.stderr)
        summary, code = comp.summary(), 1
    finally:
        link.close()
        if log is not None:
            log.close(summary or comp.summary())
        if zt is not None:
            zt.close()
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    if args.weights_out and "position" in summary:
        keep = ("P", "K", "L", "status", "iterations", "v_estimate", "error_vs_gare", "error_vs_nominal")
        Path(args.weights_out).write_text(json.dumps(
            {g: {k: summary[g][k] for k in keep if k in summary[g]} for g in ("position", "attitude")}, indent=1))
    if not args.quiet and "J1" in summary:
        print(f"uav-ctl: {summary['ticks']} ticks, J1 = {summary['J1']:.3f}, J2 = {summary['J2']:.4f}, "
              f"RMS position error after 10 s {summary['rms_pos_after_10s']:.3f} m, "
              f"{summary['realtime_factor']:.1f}x real time", file=sys.stderr)
        corr = summary.get("velocity", {}).get("correction_rms_m_s")
        if corr is not None:
            print("uav-ctl: the vehicle's velocity was corrected to its position's rate of change by "
                  f"{', '.join(f'{c:.3f}' for c in corr)} m/s RMS (ENU x, y, z)", file=sys.stderr)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
