"""``uav-conformance``: what an autopilot answers to one scripted client sequence (``record``), and
a real autopilot's record beside our SITL's (``diff``). See :mod:`tools.conformance`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tools.cli_errors import INPUT_ERRORS, check_readable, check_writable, fail, positive


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-conformance", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="run the sequence against a target and write what it answered")
    r.add_argument("--target", required=True, metavar="CONN",
                   help="pymavlink connection string, e.g. tcp:127.0.0.1:5760 (ArduPilot SITL), udpin:0.0.0.0:14540 "
                        "(PX4 SITL), or our uav-sitl's")
    r.add_argument("--firmware", choices=("auto", "px4", "ardupilot"), default="auto",
                   help="the sequence's modes and parameter names (default: from the heartbeat)")
    r.add_argument("--ready-timeout", type=positive, default=90.0, metavar="S",
                   help="wait up to S s for a local position and a healthy pre-arm bit (default 90)")
    r.add_argument("--loss-watch", type=positive, default=15.0, metavar="S",
                   help="watch S s after the setpoints stop (default 15: PX4 without sticks descends, lands and disarms in about 10 s; ArduPilot's GUID_TIMEOUT is 3 s)")
    r.add_argument("--land-timeout", type=positive, default=40.0, metavar="S",
                   help="wait S s for the disarm after NAV_LAND, then force it (default 40)")
    r.add_argument("--json", required=True, metavar="FILE")
    r.add_argument("--quiet", action="store_true")
    d = sub.add_parser("diff", help="a real autopilot's record beside ours: a Markdown table")
    d.add_argument("real", metavar="REAL.json")
    d.add_argument("ours", metavar="OURS.json")
    args = p.parse_args(argv)
    from tools import conformance

    try:
        if args.cmd == "record":
            check_writable(args.json, "--json", make_dirs=True)
            say = None if args.quiet else (lambda text: print(f"uav-conformance: {text}", file=sys.stderr, flush=True))
            rec = conformance.record(args.target, args.firmware, args.ready_timeout, say, args.loss_watch,
                                     args.land_timeout)
            Path(args.json).write_text(json.dumps(rec, indent=1) + "\n")
            if not args.quiet:
                print(f"uav-conformance: {len(rec['steps'])} steps recorded in {args.json}"
                      + (f" (incomplete: {rec['incomplete']})" if "incomplete" in rec else ""), file=sys.stderr)
            return 0
        check_readable(args.real, "REAL.json")
        check_readable(args.ours, "OURS.json")
        real, ours = json.loads(Path(args.real).read_text()), json.loads(Path(args.ours).read_text())
    except (RuntimeError, *INPUT_ERRORS) as exc:
        return fail("uav-conformance", exc)
    rows = conformance.diff(real, ours)
    print(f"| behaviour | {real.get('firmware', 'real')} ({Path(args.real).name}) | ours ({Path(args.ours).name}) | |")
    print("|---|---|---|---|")
    for key, a, b, ok in rows:
        show = [v if v == "—" else json.dumps(v, ensure_ascii=False) for v in (a, b)]
        print(f"| {key} | {show[0]} | {show[1]} | {'same' if ok else '**different**'} |")
    n = sum(ok for *_, ok in rows)
    print(f"\n{n} of {len(rows)} the same", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
