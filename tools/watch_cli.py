"""``uav-watch``: a live terminal view of one or more vehicles' learners, costs and errors (Zenoh)."""

from __future__ import annotations

import argparse
import json
import os
import queue
import select
import signal
import sys
import threading
import time

from bridge.zenoh_telemetry import DEFAULT_ENDPOINT, ZenohSettings, open_session
from tools.cli_errors import INPUT_ERRORS, check_readable, fail, positive


def _render(latest: dict) -> str:
    lines = [f"uav-watch  {time.strftime('%H:%M:%S')}  ({len(latest)} keys)"]
    vehicles = sorted({k.split("/")[1] for k in latest})
    for v in vehicles:
        st = latest.get(f"uav/{v}/status", {})
        cost = latest.get(f"uav/{v}/cost", {})
        tr = latest.get(f"uav/{v}/tracking", {})
        lines.append(f"vehicle {v}: {st.get('phase', '?')}  t = {tr.get('t', 0):7.2f} s  "
                     f"J1 = {cost.get('J1', float('nan')):.3f}  J2 = {cost.get('J2', float('nan')):.4f}  "
                     f"|e_pos| = {tr.get('position_error_norm', float('nan')):.3f} m  e_yaw = {tr.get('yaw_error', float('nan')):+.3f} rad")
        for game in ("position", "attitude"):
            w = latest.get(f"uav/{v}/learner/{game}/weights")
            if not w:
                continue
            K = w.get("K")
            kdiag = " ".join(f"{K[i][i]:.4f}/{K[i][i + 3]:.4f}" for i in range(3)) if K else "-"
            lines.append(f"  {game:8s} it {w.get('iteration', 0):2d}  res {w.get('residual') or 0:.1e}  "
                         f"K(pos/rate per axis) {kdiag}  — {w.get('status_text', '')}")
    return "\n".join(lines)


def _write_all(fd: int, data: bytes) -> None:
    """All of ``data`` to fd, retrying while a non-blocking descriptor is full. (Through sys.stdout, a
    block of lines went missing mid-line in loaded test runs, cause not found; written this way, none.)"""
    view = memoryview(data)
    while view:
        try:
            view = view[os.write(fd, view):]
        except BlockingIOError:
            select.select([], [fd], [], 1.0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-watch", description=__doc__.splitlines()[0])
    p.add_argument("--sysid", default="*", help="vehicle system id (default: all)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help=f"peer to connect to (default {DEFAULT_ENDPOINT})")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="listen instead (start before uav-ctl: it finds the port taken and connects here)")
    p.add_argument("--zenoh-config", metavar="FILE")
    p.add_argument("--scouting", action="store_true")
    p.add_argument("--duration", type=positive, help="exit after S seconds")
    p.add_argument("--json-lines", action="store_true", help="print every message as a JSON line instead of the view")
    args = p.parse_args(argv)
    connect = args.connect or ([] if args.listen else [DEFAULT_ENDPOINT])
    settings = ZenohSettings(listen=args.listen or [], connect=connect, config_file=args.zenoh_config,
                             scouting=args.scouting)
    try:
        if args.zenoh_config:
            check_readable(args.zenoh_config, "--zenoh-config file")
        session = open_session(settings)
    except (RuntimeError, *INPUT_ERRORS) as exc:
        return fail("uav-watch", exc)
    latest: dict[str, dict] = {}
    lock = threading.Lock()
    lines: queue.SimpleQueue[str] = queue.SimpleQueue()

    def on_sample(sample) -> None:  # noqa: ANN001
        # runs on a Zenoh thread: it must never block (a slow reader of our stdout would stall the session
        # and, at exit, its undeclare), so the lines are written by the main thread
        key = str(sample.key_expr)
        try:
            obj = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            latest[key] = obj
        if args.json_lines:
            lines.put(json.dumps({"key": key, **obj}))

    def write_lines() -> None:
        out = []
        while True:
            try:
                out.append(lines.get_nowait())
            except queue.Empty:
                break
        if out:
            _write_all(sys.stdout.fileno(), ("\n".join(out) + "\n").encode())

    # SIGINT and SIGTERM end the watch between two writes (an exception raised inside a write could
    # leave a torn line behind)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    sub = session.declare_subscriber(f"uav/{args.sysid}/**", on_sample)
    end = time.monotonic() + args.duration if args.duration else None
    try:
        while not stop.wait(0.1 if args.json_lines else 0.5) and (end is None or time.monotonic() < end):
            if args.json_lines:
                write_lines()
                continue
            with lock:
                view = _render(latest)
            sys.stdout.write("\x1b[2J\x1b[H" + view + "\n" if sys.stdout.isatty() else view + "\n")
            sys.stdout.flush()
    finally:
        sub.undeclare()
        session.close()
    if args.json_lines:
        write_lines()  # what arrived before the subscriber was undeclared
    return 0
