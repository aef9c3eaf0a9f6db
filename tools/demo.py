"""``uav-demo`` (``make demo``): the SITL and a companion as two processes, flying a scripted hover.

Starts ``uav-sitl`` (rigid-body model, hover scenario, lockstep) on free loopback ports, flies the
minimal pymavlink client of :mod:`tools.hover_client` (stream, OFFBOARD, arm, climb, hover, go
silent), watches the failsafe land the vehicle, and writes an altitude plot: the vehicle's side of
the MAVLink contract with no controller of ours in the loop (``make demo`` flies the games, with
``uav-fly``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from sitl_sim.link import free_udp_port
from tools.cli_errors import fail, positive



def _plot(log, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s[0] for s in log.samples]
    z = [s[1] for s in log.samples]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, z, label="altitude (from LOCAL_POSITION_NED, -z)")
    for when, label, color in (
        (log.stopped_at, "client goes silent", "tab:orange"),
        (log.failsafe_at, "failsafe", "tab:red"),
        (log.landed_at, "landed", "tab:green"),
    ):
        if when is not None:
            ax.axvline(when, color=color, ls="--", lw=1, label=f"{label} ({when:.2f} s)")
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("altitude [m]")
    ax.set_title("uav-sitl (rigid body, lockstep) flown by a plain pymavlink client")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower center")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-demo", description=__doc__.splitlines()[0])
    p.add_argument("--model", choices=("paper", "rigid"), default="rigid")
    p.add_argument("--altitude", type=positive, default=2.0, help="hover altitude [m] (default 2)")
    p.add_argument("--hover", type=positive, default=10.0, help="hover time [s] (default 10)")
    p.add_argument("--out", default="out", help="directory for the plot and summaries (default out/)")
    args = p.parse_args(argv)
    from tools.hover_client import fly_hover

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return fail("uav-demo", f"--out {out}: cannot create the directory ({exc.strerror})")
    vport, cport = free_udp_port(), free_udp_port()
    exe = Path(sys.executable).parent / "uav-sitl"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "tools.sitl_cli"]
    summary_path = out / "demo_sitl_summary.json"
    cmd += ["--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}", "--model", args.model,
            "--scenario", "hover", "--lockstep", "--summary-json", str(summary_path)]
    print(f"uav-demo: starting {' '.join(Path(c).name if i == 0 else c for i, c in enumerate(cmd))}", flush=True)
    wall0 = time.monotonic()
    proc = subprocess.Popen(cmd)
    try:
        log = fly_hover(f"udpin:127.0.0.1:{cport}", altitude=args.altitude, hover_s=args.hover, progress=True)
    except (TimeoutError, OSError) as exc:
        print(f"uav-demo: error: {exc}", file=sys.stderr)
        return 1
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    wall = time.monotonic() - wall0
    if log.failsafe_at is None or log.landed_at is None or log.stopped_at is None:
        print("uav-demo: error: the vehicle did not fail safe and land as expected", file=sys.stderr)
        return 1
    plot = out / "demo_hover.png"
    _plot(log, plot)
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    print()
    print(f"  hover thrust read from MPC_THR_HOVER : {log.hover_thrust:.3f}")
    print(f"  failsafe after the last setpoint     : {log.failsafe_at - log.stopped_at:.2f} s (COM_OF_LOSS_T = 1 s)")
    print(f"  touchdown speed                      : {summary.get('touchdown_speed_max', float('nan')):.2f} m/s")
    print(f"  simulated {log.samples[-1][0]:.1f} s in {wall:.1f} s wall (the silent tail runs in real time)")
    print(f"  plot                                 : {plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
