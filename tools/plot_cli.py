"""``uav-plot``: the paper's figures as PNG files (xy figure eight, 3-D path, states vs references,
weight convergence, tracking errors) — from flight logs (``uav-plot LOG.mcap ...``) or from
in-process flights of a few controllers."""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tools.cli_errors import INPUT_ERRORS, fail, positive
from tools.compare_cli import CONTROLLERS


def _fly(name: str, duration: float, seed: int):  # noqa: ANN202
    from sitl_sim.vehicle import load_vehicle
    from tools.flight_case import build
    from tools.harness import fly

    v = load_vehicle()
    ctrl = build(name, v, v, seed)
    return name, fly(ctrl, duration=duration, vehicle=v), ctrl


def log_flight(path: str):  # noqa: ANN201 - (FlightLog-like, controller-like)
    """A flight log as the arrays the plots take, and its learners' histories."""
    import json
    from types import SimpleNamespace

    import numpy as np

    from bridge.mcap_log import LogReadError, log_vehicle, read_log
    from controller.games import NominalModel, attitude_game, position_game
    from controller.learning.bases import linear_basis, quadratic_basis
    from controller.learning.irl import Bases
    from controller.learning.policy_iteration import Iteration

    ticks, iters = [], {"position": [], "attitude": []}
    with read_log(path) as reader:
        vehicle = log_vehicle(reader, path, required=False)
        for _, channel, message in reader.iter_messages(topics=["/controller/tick", "/learner/position/iteration",
                                                                 "/learner/attitude/iteration"]):
            d = json.loads(message.data)
            if channel.topic == "/controller/tick":
                ticks.append(d)
            else:
                iters[d["game"]].append(d)
    if not ticks:
        raise LogReadError(f"log {path} has no /controller/tick messages (a uav-sitl ground-truth log?); "
                           "give a flight log of uav-ctl --log")
    arr = lambda k: np.array([t[k] for t in ticks], dtype=float)  # noqa: E731
    xi1, xi2 = arr("xi1"), arr("xi2")
    ref_pos = arr("ref_pos")
    pos = arr("position") if ticks[0].get("position") is not None else ref_pos + xi1[:, :3]
    eul = arr("euler") if ticks[0].get("euler") is not None else arr("attitude_ref") + xi2[:, :3]
    log = SimpleNamespace(t=arr("t"), position=pos, ref_position=ref_pos, euler=eul, ref_euler=eul - xi2[:, :3],
                          xi1=xi1, xi2=xi2, truth_disturbance=np.zeros((len(ticks), 6)))
    model = NominalModel.from_vehicle(vehicle) if vehicle is not None else NominalModel()
    bases = Bases(quadratic_basis(6), linear_basis(6), linear_basis(6))
    learners = []
    for game, g in (("position", position_game(model)), ("attitude", attitude_game(model))):
        hist = [Iteration(d["iteration"], np.array(d["Wc"]), -np.array(d["K"]).T, np.array(d["L"]).T, d["step"],
                          d["residual"], d["windows"]) for d in iters[game]]
        learners.append(SimpleNamespace(game=g, name=game, history=hist, describe=lambda game=game: f"{game}: no iterations"))
    return log, SimpleNamespace(learners=learners, bases=bases, games=tuple(lr.game for lr in learners))


def plot_logs(paths: list[str], out: Path) -> list[Path]:
    """The paper's figures of these flight logs, written in ``out``; an unreadable log raises ``LogReadError``."""
    if len({Path(p).stem for p in paths}) != len(paths):
        raise ValueError(f"two logs have the same name {sorted(Path(p).stem for p in paths)}: the figures name "
                         "each flight by its file name; rename one")
    flights = {Path(p).stem: log_flight(p) for p in paths}
    from tools import plots  # matplotlib: only once every log has been read

    logs = {name: f[0] for name, f in flights.items()}
    written = [plots.plot_xy(logs, out / "xy.png"), plots.plot_3d(logs, out / "path3d.png"),
               plots.plot_errors(logs, out / "errors.png")]
    for name, (log, ctrl) in flights.items():
        written.append(plots.plot_states(log, name, out / f"states_{name}.png"))
        if any(lr.history for lr in ctrl.learners):
            written.append(plots.plot_convergence(ctrl, name, out / f"convergence_{name}.png"))
    return written


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-plot", description=__doc__.splitlines()[0])
    p.add_argument("logs", nargs="*", metavar="LOG.mcap", help="flight logs to plot (default: fly in process)")
    p.add_argument("--out", default="out/plots", help="directory for the PNG files (default out/plots)")
    p.add_argument("--controllers", default="r3f2-irl,gd-rl,gare-hinf,pid,r3f2-irl-ff")
    p.add_argument("--duration", type=positive, default=150.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.logs:
        try:
            for w in plot_logs(args.logs, Path(args.out)):
                print(f"uav-plot: wrote {w}", file=sys.stderr)
        except INPUT_ERRORS as exc:
            return fail("uav-plot", exc)
        return 0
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
