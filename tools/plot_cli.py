"""``uav-plot``: fly the paper scenario in process with a few controllers and write the paper's
figures as PNG files (xy figure eight, 3-D path, states vs references, weight convergence,
tracking-error comparison)."""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tools.compare_cli import CONTROLLERS


def _fly(name: str, duration: float, seed: int):  # noqa: ANN202
    from sitl_sim.vehicle import load_vehicle
    from tools.compare_cli import build
    from tools.harness import fly

    v = load_vehicle()
    ctrl = build(name, v, v, seed)
    return name, fly(ctrl, duration=duration, vehicle=v), ctrl


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-plot", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/plots", help="directory for the PNG files (default out/plots)")
    p.add_argument("--controllers", default="r3f2-irl,gd-rl,gare-hinf,pid,r3f2-irl-ff")
    p.add_argument("--duration", type=float, default=150.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        p.error(f"unknown controller(s) {bad}; choose from {', '.join(CONTROLLERS)}")
    from tools import plots

    out = Path(args.out)
    print(f"uav-plot: flying {', '.join(names)} ...", file=sys.stderr, flush=True)
    with ProcessPoolExecutor() as pool:
        results = list(pool.map(_fly, names, [args.duration] * len(names), [args.seed] * len(names)))
    logs = {name: log for name, log, _ in results}
    written = [plots.plot_xy(logs, out / "xy.png"), plots.plot_3d(logs, out / "path3d.png"),
               plots.plot_errors(logs, out / "errors.png")]
    for name, log, ctrl in results:
        written.append(plots.plot_states(log, name, out / f"states_{name}.png"))
        if getattr(ctrl, "learners", ()) and any(lr.history for lr in ctrl.learners):
            written.append(plots.plot_convergence(ctrl, name, out / f"convergence_{name}.png"))
    for w in written:
        print(f"uav-plot: wrote {w}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
