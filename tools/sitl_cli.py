"""``uav-sitl``: the simulated vehicle as its own process (PX4 SITL's offboard link by default)."""

from __future__ import annotations

import argparse
import json
import sys

from sitl_sim.link import UdpEndpoint, load_signing_key, parse_hostport
from sitl_sim.scenario import SCENARIOS
from sitl_sim.server import SitlConfig, SitlServer
from sitl_sim.vehicle import default_vehicle_text, load_vehicle
from tools.cli_errors import INPUT_ERRORS, check_writable, fail, non_negative, positive


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-sitl",
        description="Simulated PX4-like quadrotor speaking MAVLink 2 over UDP. "
        "Defaults match PX4 SITL's offboard link: bind 14580, send to 127.0.0.1:14540.",
    )
    p.add_argument("--local", default="0.0.0.0:14580", help="UDP address to bind, [HOST:]PORT (default 0.0.0.0:14580)")
    p.add_argument("--remote", default="127.0.0.1:14540", help="where telemetry goes, HOST:PORT (default 127.0.0.1:14540)")
    p.add_argument("--model", choices=("paper", "rigid"), default="paper", help="plant model (default paper)")
    p.add_argument("--scenario", choices=SCENARIOS, default="paper", help="scenario (default paper)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="advance one step per setpoint stamped for it")
    mode.add_argument("--speed", type=positive, default=1.0, help="real-time factor when not in lockstep (default 1)")
    p.add_argument("--lockstep-timeout", type=positive, default=0.5, help="wall seconds to wait for a setpoint (default 0.5)")
    p.add_argument("--companion-pid", type=int, metavar="PID",
                   help="lockstep: wait for a slow companion while process PID lives and the vehicle is armed in its "
                        "mode, however long, instead of free-running after --lockstep-timeout (uav-fly gives its "
                        "uav-ctl's); when PID ends the vehicle free-runs and its failsafe acts")
    p.add_argument("--companion-timeout", type=non_negative, default=10.0, metavar="S",
                   help="lockstep without --companion-pid: armed in the companion's mode, wait for its setpoint while "
                        "anything came from it within S s of wall time (default 10; 0: free-run after "
                        "--lockstep-timeout)")
    p.add_argument("--lockstep-spin", type=non_negative, default=0.0003, metavar="S",
                   help="busy-poll S wall seconds for the setpoint before sleeping (default 0.0003; 0 saves CPU)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--allow-sysid", type=int, action="append", metavar="N",
                   help="accept commands and setpoints only from this system id (repeatable; default any)")
    p.add_argument("--allow-compid", type=int, action="append", metavar="N",
                   help="... and only from this component id (repeatable; e.g. 191, the onboard computer)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 raw bytes or 64 hex digits)")
    p.add_argument("--gcs", metavar="HOST:PORT", help="also talk to a ground station there (e.g. 127.0.0.1:14550)")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle file, TOML or .json (default: the paper's quadrotor)")
    p.add_argument("--disturbance", metavar="FILE", help="disturbance/wind profile CSV replacing the scenario's")
    p.add_argument("--duration", type=positive, metavar="S", help="stop S simulated seconds after the scenario starts")
    p.add_argument("--control-period", type=positive, default=0.01, help="control period [s] (default 0.01)")
    p.add_argument("--physics-rate", type=positive, default=1000.0, help="RK4 rate [Hz] (default 1000, minimum 1000)")
    p.add_argument("--summary-json", metavar="FILE", help="write the exit summary as JSON")
    p.add_argument("--log", metavar="FILE.mcap", help="log the ground truth (state, d, commands) for evaluation")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="publish uav/<sysid>/sitl/status (mode, armed, failsafe) to this Zenoh peer, e.g. uav-ctl's")
    p.add_argument("--tcp", metavar="[HOST:]PORT",
                   help="serve the main link as a TCP server instead of UDP (ArduPilot SITL's is 5760); "
                        "--local/--remote are then not used")
    p.add_argument("--firmware", choices=("px4", "ardupilot"), default="px4",
                   help="the autopilot it behaves as on the wire (default px4; docs/sitl.md#firmware-personalities)")
    p.add_argument("--ready-time", type=non_negative, metavar="S",
                   help="simulated seconds until the vehicle may arm (its estimator's start): ardupilot default 2 "
                        "(real SITL ~33), px4 default 0 (its record uses 2)")
    p.add_argument("--stock-params", action="store_true",
                   help="px4: leave out this SITL's own airframe parameters (UAV_MASS, UAV_THR_MAX, UAV_TRQ_MAX_*): a "
                        "companion then takes it for stock PX4 (uav-ctl: its px4 dialect, as on the real PX4 SITL)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", type=_param,
                   help="set a parameter at boot, as PARAM_SET would (repeatable), e.g. COM_OBL_RC_ACT=4: land when "
                        "the offboard setpoints stop")
    p.add_argument("--sensors", default="none", metavar="PRESET|FILE",
                   help="what the estimator reports instead of the truth: none (default), ekf-good, ekf-typical, "
                        "ekf-poor, or a TOML file of sitl_sim.sensors.SensorModel keys")
    p.add_argument("--sensor-seed", type=int, default=0, help="seed of the sensor errors (default 0)")
    p.add_argument("--print-sensors", metavar="PRESET", help="print a sensor preset as a TOML file and exit")
    p.add_argument("--print-vehicle", action="store_true", help="print the default vehicle file and exit")
    p.add_argument("--quiet", action="store_true", help="no start-up and exit lines (see --summary-json)")
    return p


def _param(text: str) -> tuple[str, float]:
    """--param NAME=VALUE."""
    name, sep, value = text.partition("=")
    try:
        if not sep or not name.strip():
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with a number, e.g. COM_OBL_RC_ACT=4, got {text!r}") from None


def _local(text: str, what: str = "--local") -> tuple[str, int]:
    """--local / --tcp: [HOST:]PORT, all interfaces if no host is given."""
    host, port = parse_hostport(text, what)
    return (host, port) if ":" in text else ("0.0.0.0", port)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.print_vehicle:
        sys.stdout.write(default_vehicle_text())
        return 0
    if args.print_sensors:
        from sitl_sim.sensors import load_sensors

        try:
            sys.stdout.write(load_sensors(args.print_sensors).to_toml())
        except INPUT_ERRORS as exc:
            return fail("uav-sitl", exc)
        return 0
    try:
        cfg = SitlConfig(
            local=_local(args.local),
            remote=parse_hostport(args.remote, "--remote"),
            model=args.model,
            scenario=args.scenario,
            firmware=args.firmware,
            tcp=_local(args.tcp, "--tcp") if args.tcp else None,
            ready_time=args.ready_time,
            stock_params=args.stock_params,
            params=tuple(args.param),
            lockstep=args.lockstep,
            speed=args.speed,
            sysid=args.sysid,
            signing_key=load_signing_key(args.signing_key) if args.signing_key else None,
            gcs=parse_hostport(args.gcs, "--gcs") if args.gcs else None,
            vehicle_file=args.vehicle,
            disturbance_file=args.disturbance,
            duration=args.duration,
            control_period=args.control_period,
            physics_rate=args.physics_rate,
            lockstep_timeout=args.lockstep_timeout,
            lockstep_spin=args.lockstep_spin,
            companion_pid=args.companion_pid,
            companion_timeout=args.companion_timeout,
            allow_sysids=tuple(args.allow_sysid) if args.allow_sysid else None,
            allow_compids=tuple(args.allow_compid) if args.allow_compid else None,
            summary_json=args.summary_json,
            truth_log=args.log,
            zenoh_connect=tuple(args.zenoh_connect or ()),
            sensors=args.sensors,
            sensor_seed=args.sensor_seed,
        )
        from sitl_sim.sensors import load_sensors

        load_sensors(cfg.sensors)  # a bad preset or file is said here, with its reason
        vehicle = load_vehicle(cfg.vehicle_file)
        for path, option in ((args.summary_json, "--summary-json"), (args.log, "--log")):
            if path:
                check_writable(path, option, make_dirs=option == "--log")
        if cfg.local[1]:
            UdpEndpoint("offboard", cfg.local, None, cfg.sysid).close()  # a port in use fails now, not after warm-up
        server = SitlServer(cfg, vehicle)
    except INPUT_ERRORS as exc:
        return fail("uav-sitl", exc)
    if not args.quiet:
        local = server.main.local
        print(
            f"uav-sitl: {cfg.model} model, {cfg.scenario} scenario, {'lockstep' if cfg.lockstep else f'real time x{cfg.speed:g}'}, "
            f"{cfg.firmware} firmware, sysid {cfg.sysid}, "
            + (f"TCP server on {local[0]}:{local[1]}" if cfg.tcp else
               f"listening on {local[0]}:{local[1]}, sending to {cfg.remote[0]}:{cfg.remote[1]}")
            + (", signed" if cfg.signing_key else "") + (f", sensors {cfg.sensors}" if cfg.sensors != "none" else ""),
            file=sys.stderr,
            flush=True,
        )
    try:
        summary = server.run()
    finally:
        server.close()
    if not args.quiet:
        print("uav-sitl: " + json.dumps(summary.__dict__), file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
