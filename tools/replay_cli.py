"""``uav-replay``: flight logs (MCAP) — ``info`` (duration, channels, counts, summary costs),
``relearn`` (feed the logged learner inputs to fresh learners: the flight's weights, bit for bit), ``truth``
(the estimator and the learner against the vehicle's ground truth, where the log has it)
and ``--recover IN OUT`` (a log cut short by a killed process: everything up to its last chunk)."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from bridge.mcap_log import LogReadError, check_log_file, log_vehicle, read_log
from tools.cli_errors import INPUT_ERRORS, check_writable, fail, positive


def _raw_frames(reader, path: str, topics: list[str]):  # noqa: ANN001, ANN202 - McapReader -> its messages
    """The messages on ``topics`` (raw MAVLink frames); a log without those channels is an error."""
    summary = reader.get_summary()
    have = {c.topic for c in summary.channels.values()} if summary is not None else set()
    if not have & set(topics):
        raise LogReadError(f"log {path} has no {' or '.join(topics)} channel (a uav-sitl ground-truth log?); "
                           "give a flight log of uav-ctl --log")
    return (m for _, _, m in reader.iter_messages(topics=topics))


def info(path: str) -> dict:
    """Duration, channels and message counts, metadata and dropouts of a log."""
    with read_log(path) as reader:
        summary = reader.get_summary()
        counts: Counter = Counter()
        t_min = t_max = None
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            channels = {c.id: c.topic for c in summary.channels.values()}
            for cid, n in st.channel_message_counts.items():
                counts[channels.get(cid, str(cid))] = n
            t_min, t_max = st.message_start_time, st.message_end_time
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        # dropouts: gaps in the vehicle's clock between consecutive controller ticks (> 1.5 periods)
        stamps = [json.loads(m.data)["time_boot_ms"] for _, _, m in reader.iter_messages(topics=["/controller/tick"])]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    period = sorted(gaps)[len(gaps) // 2] if gaps else 0
    dropouts = [g for g in gaps if period and g > 1.5 * period]
    return {"file": path, "duration_s": (t_max - t_min) / 1e9 if t_min is not None else None,
            "messages": sum(counts.values()), "channels": dict(sorted(counts.items())), "metadata": meta,
            "ticks": len(stamps), "tick_period_ms": period, "dropouts": len(dropouts),
            "longest_dropout_ms": max(dropouts) if dropouts else 0}


def window_costs(path: str, start: float = 0.0, end: float | None = None) -> dict:
    """J̄₁, J̄₂ and the position and yaw errors over the flight's scenario time [start, end] [s], from its
    logged controller ticks (``/controller/tick``: ξ and u as the flight's summary took them), by the
    summary's own rule (controller.metrics): over the whole flight, the summary's figures exactly. For
    comparing flights after a switch, say, or over the same stretch of a reference."""
    import numpy as np

    from controller.metrics import flight_metrics

    with read_log(path) as reader:
        ticks = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/controller/tick"])]
    if not ticks:
        raise LogReadError(f"log {path} has no controller ticks (/controller/tick): give a log of uav-ctl or uav-fly --log")
    t = np.array([d["t"] for d in ticks])
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.01  # the summary's period: over all the flight's ticks
    hi = t[-1] if end is None else end
    keep = (t >= start) & (t <= hi)
    if not keep.any():
        raise ValueError(f"log {path} has no controller ticks in [{start:g}, {hi:g}] s (it flew {t[0]:g} to {t[-1]:g} s): "
                         "choose --from/--to inside the flight")
    xi1, u1, xi2, u2 = (np.array([d[k] for d in ticks])[keep] for k in ("xi1", "u1", "xi2", "u2"))
    m = flight_metrics(t[keep], xi1, u1, xi2, u2, xi2[:, 2], dt)
    return {"from_s": float(t[keep][0]), "to_s": float(t[keep][-1]), "ticks": int(keep.sum()), "J1": m.J1, "J2": m.J2,
            "rms_pos": m.rms_pos, "max_pos": m.max_pos, "rms_yaw": m.rms_yaw}


def recover(src: str, dst: str) -> dict:
    """Copy every message readable from ``src`` (possibly truncated) into a well-formed ``dst``."""
    from mcap.reader import NonSeekingReader
    from mcap.writer import Writer

    check_log_file(src, complete=False)
    if Path(dst).resolve() == Path(src).resolve():
        raise ValueError(f"--recover {src} {dst}: OUT must be another file than IN")
    n = 0
    schemas, channels = {}, {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout, enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library="uav-games recover")
        reader = NonSeekingReader(fin, validate_crcs=True)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                              schemas.get(channel.schema_id, 0), dict(channel.metadata))
                w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                              message.sequence)
                n += 1
        except Exception as exc:  # noqa: BLE001 - the end of a truncated file is expected here
            reason = f"{type(exc).__name__}: stopped at the first damaged or missing record"
        else:
            reason = "complete"
        w.add_metadata("recovered", {"from": str(src), "messages": str(n), "end": reason})
        w.finish()
    return {"recovered_messages": n, "end": reason, "out": dst}


def _bit_equal(a, b) -> bool:
    """JSON values equal bit for bit: same keys, same lengths, numbers equal with their sign (-0.0 is
    not 0.0), NaN equal to NaN."""
    import math

    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_bit_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_bit_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    return a == b


def _same_iteration(relearned: dict, flown: dict) -> bool:
    """One iteration relearned from the log equals the one the flight logged: every quantity the
    iteration record holds (P, K, L = W_dᵀ, W_c, the model-free learner's further unknowns, the step,
    the residual, the windows), bit for bit; a quantity only one of them has makes them differ."""
    return _bit_equal(relearned, {k: v for k, v in flown.items() if k != "game"})


def relearn(path: str, solver: str | None = None, vehicle_file: str | None = None,
            replace: dict[str, list[dict]] | None = None) -> dict:
    """Re-run the learners of a flight on exactly what they ingested; compare with the flight.

    ``vehicle_file`` replaces the vehicle file the flight carried: the nominal learner's v estimate
    then changes with it; the model-free learner, which never reads it, must give the same weights.
    ``replace`` (evaluation: what the learner would have learned on other signals, ``uav-replay truth``):
    for a game, the input records to ingest instead of the logged ones, in their order (as many); only
    the games named are re-run then (with the calm gate, ``disturbance = "gate"``, they are gated alone).
    """
    import dataclasses
    from types import SimpleNamespace

    import numpy as np

    from controller.games import NominalModel, attitude_game, position_game
    from controller.learning.bases import linear_basis, quadratic_basis
    from controller.learning.irl import Bases
    from controller.learning.learner import LearnerConfig, LearnerStatus, OnlineLearner
    from controller.report import game_report

    with read_log(path) as reader:
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        flight = meta.get("flight", {})
        if not flight.get("learner_config"):
            raise LogReadError(f"log {path} has no learner settings (flown with --no-learn, or a uav-sitl log?); "
                               "give a flight log of uav-ctl --log with learning on")
        vehicle = log_vehicle(reader, path)
        records = []  # (game, kind, record) in the order they were written
        sample_times = meta.get("summary", {}).get("sample_times")  # a log cut short has no summary:
        for _, channel, message in reader.iter_messages(log_time_order=False):
            if sample_times is None and channel.topic == "/controller/status":  # its status records say it
                sample_times = json.loads(message.data).get("sample_times")
            parts = channel.topic.split("/")
            if len(parts) == 4 and parts[1] == "learner" and parts[3] in ("input", "iteration", "restart") and \
                    parts[2] in ("position", "attitude"):
                records.append((parts[2], parts[3], json.loads(message.data)))
        cfg = LearnerConfig.from_dict(json.loads(flight["learner_config"]))
        K0 = [np.array(k) for k in json.loads(flight["behaviour_gains"])]
    if cfg.v_estimate == "model-free" and cfg.model_free.estimator != "ls":
        raise ValueError(f"{path}: this flight learned with instrumental variables (model_free.estimator = "
                         f"{cfg.model_free.estimator!r}); relearn rebuilds least-squares learners only (the log does not "
                         "keep the exploration's frequencies and multiples the instruments are made of)")
    if solver:
        cfg = dataclasses.replace(cfg, solver=solver)
    if vehicle_file is not None:
        from sitl_sim.vehicle import load_vehicle

        vehicle = load_vehicle(vehicle_file)
    model = NominalModel.from_vehicle(vehicle)
    bases = Bases(quadratic_basis(6), linear_basis(6), linear_basis(6))
    games = (position_game(model), attitude_game(model))
    if cfg.v_estimate == "model-free":  # the same learners the controller built, and nothing of the vehicle file
        from controller.learning.model_free_learner import ModelFreeLearner, calm_gate

        mf = cfg.model_free
        gate = calm_gate(mf)
        learners = [ModelFreeLearner(g.name, g.costs, k, cfg, float(flight.get("control_period", 0.01)), w, gate, i,
                                     terms=mf.attitude_terms if g.name == "attitude" else "none")
                    for i, (g, k, w) in enumerate(zip(games, K0, ((), (2,))))]
    else:
        gate = None
        learners = [OnlineLearner(g, bases, k, cfg) for g, k in zip(games, K0)]
    # a real autopilot's stamps are its samples' instants: the flight's learners built windows by time
    stamped = sample_times == "stamped"
    for lr in learners:
        lr.stamped = stamped
    index = {"position": 0, "attitude": 1}
    if replace is not None:
        for game, rows in replace.items():
            logged = sum(1 for g, kind, _ in records if g == game and kind == "input")
            if len(rows) != logged:
                raise ValueError(f"relearn: {len(rows)} {game} input records to replace the log's {logged}")
        feed = {game: iter(rows) for game, rows in replace.items()}
        records = [(g, kind, next(feed[g]) if kind == "input" else d) for g, kind, d in records if g in feed]
    for name, i in index.items():
        if not any(g == name and kind == "input" for g, kind, _ in records):
            # this game never learned in flight (the autopilot closed its loop): neither here, and its
            # share of the calm-phase gate is retired at once, as the flight's was
            learners[i].status = LearnerStatus.DISABLED
            if gate is not None:
                gate.retire(i)
    flown: dict[str, list] = {"position": [], "attitude": []}
    ended: dict[str, float] = {}  # [s] the flight time at which each game's learner ended (learned or gave up)
    inputs = 0
    for game, kind, d in records:
        if kind == "iteration":
            flown[game].append(d)
            continue
        lr = learners[index[game]]
        if kind == "restart":  # the flight's learner started its data afresh here (e.g. an input lag found)
            lr.discard_data(d["why"], d.get("terms"))
            continue
        if lr.done:
            continue
        if cfg.v_estimate == "model-free":
            lr.ingest(d["t"], np.array(d["y"]), np.array(d["yd"]), np.array(d["u"]) if d["u"] else None,
                      np.array(d["ref"]), np.array(d["ref_nodes"]))
        else:
            lr.ingest_tick(d["t"], np.array(d["y"]), np.array(d["yd"]), np.array(d["u"]), np.array(d["ref"]),
                           np.array(d["ref_nodes"]), tuple(d["wrap"]))
        inputs += 1
        if d["work"]:
            lr.work()
            if lr.done:
                ended.setdefault(game, float(d["t"]))
                if gate is not None:
                    gate.retire(index[game])
    ctrl = SimpleNamespace(learners=learners, bases=bases, games=games)
    out: dict = {"log": path, "solver": cfg.solver, "inputs": inputs}
    for name, i in index.items():
        rep = game_report(ctrl, i)
        hist = rep["history"]  # every iteration the flight logged, those on data a restart dropped first
        same = solver is None or solver == json.loads(flight["learner_config"]).get("solver")
        rep["identical_to_flight"] = len(hist) == len(flown[name]) and all(
            _same_iteration(a, b) for a, b in zip(hist, flown[name])) if same else None
        if cfg.v_estimate == "model-free" and learners[i].history:
            rep.update(_against_identified(records, name, learners[i], games[i].costs, cfg.max_interval, bases))
        rep["ended_at_s"] = ended.get(name)
        out[name] = rep
    return out


def _against_identified(records: list, game: str, lr, costs, max_interval: float, bases) -> dict:  # noqa: ANN001
    """The learned P and K beside the GARE of the linear model identified from the very data the
    learner ingested (evaluation only; the learner never sees it): where nobody has the plant's truth,
    as on a real autopilot, the flight's own linearisation."""
    import numpy as np

    from controller.gare import relative_error, solve_gare
    from tools.ground_truth import axis_errors, identify_from_learner_inputs

    rows = [d for g, kind, d in records if g == game and kind == "input" and d["u"]]
    if len(rows) < 100:
        return {}
    t = np.array([d["t"] for d in rows])
    try:
        ident = identify_from_learner_inputs(t, np.array([d["yd"] for d in rows]), np.array([d["u"] for d in rows]),
                                             max_interval, costs, game)
    except ValueError:  # too short a flight to identify anything from (after its opening 10 s)
        return {}
    sol = solve_gare(ident.game)
    it = lr.history[-1]
    P = it.P(bases)
    return {"identified": {"A22": ident.game.F[3:, 3:].tolist(), "B": ident.game.G[3:].tolist(), "c": ident.c.tolist(),
                           "fit": ident.fit, "fits": ident.fits.tolist(), "intervals": len(rows) - 1},
            "error_vs_identified": {"P": relative_error(P, sol.P), "K": relative_error(it.K, sol.K),
                                    "P_per_axis": axis_errors(P, sol.P)}}


def to_tlog(src: str, dst: str) -> int:
    """MCAP -> .tlog (MAVProxy/QGroundControl/Mission Planner): each raw frame, in and out, after an
    8-byte big-endian µs timestamp, in log-time order."""
    import struct

    n = 0
    with read_log(src) as reader:
        frames = _raw_frames(reader, src, ["/mavlink/raw/in", "/mavlink/raw/out"])
        with open(dst, "wb") as out:
            for message in frames:
                out.write(struct.pack(">Q", message.log_time // 1000) + message.data)
                n += 1
    return n


def from_tlog(src: str, dst: str) -> int:
    """.tlog -> MCAP: every frame raw (``/mavlink/raw/in``, the tlog does not say who sent it) and decoded."""
    import struct

    from pymavlink.dialects.v20 import common as m2

    from bridge.mcap_log import FlightLog

    try:
        data = Path(src).read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read tlog {src}: {exc.strerror}") from None
    if not data:
        raise ValueError(f"tlog {src} is empty (0 bytes)")
    parser = m2.MAVLink(None)
    parser.robust_parsing = True
    frames = []
    i = 0
    while i + 8 < len(data):
        t_us = struct.unpack(">Q", data[i:i + 8])[0]
        j = i + 8
        if data[j] == 0xFD and j + 2 < len(data):
            length = 12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)
        elif data[j] == 0xFE and j + 1 < len(data):
            length = 8 + data[j + 1]
        else:
            raise ValueError(f"tlog {src}: no MAVLink frame at byte {j} (after an 8-byte timestamp): "
                             "not a .tlog, or damaged there")
        frame = data[j:j + length]
        msgs = parser.parse_buffer(frame) or []
        if msgs and not isinstance(msgs[0], m2.MAVLink_bad_data):
            frames.append((msgs[0], frame, t_us * 1000))
        i = j + length
    if not frames:
        raise ValueError(f"tlog {src} holds no valid MAVLink frame: not a .tlog")
    log = FlightLog(dst, {"source": f"tlog {src}"})
    try:
        for msg, frame, t_ns in frames:
            log.frame("in", msg, frame, t_ns=t_ns)
    finally:
        log.close()
    return len(frames)


def send(src: str, to: str, speed: float = 1.0) -> int:
    """Re-send the vehicle's logged stream (raw frames in) to ``to`` (HOST:PORT, UDP) at recorded timing."""
    import socket
    import time

    from sitl_sim.link import parse_hostport

    dest = parse_hostport(to.removeprefix("udpout:"), "--to")
    n = 0
    with read_log(src) as reader, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        t0_log = t0 = None
        for message in _raw_frames(reader, src, ["/mavlink/raw/in"]):
            if t0_log is None:
                t0_log, t0 = message.log_time, time.monotonic()
            wait = (message.log_time - t0_log) / 1e9 / speed - (time.monotonic() - t0)
            if wait > 0:
                time.sleep(wait)
            sock.sendto(message.data, dest)
            n += 1
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-replay", description=__doc__.splitlines()[0])
    p.add_argument("--recover", nargs=2, metavar=("IN", "OUT"), help="recover a truncated log into OUT")
    sub = p.add_subparsers(dest="cmd")
    i = sub.add_parser("info", help="duration, channels, message counts, summary")
    i.add_argument("log")
    i.add_argument("--json", action="store_true")
    i.add_argument("--from", dest="start", type=float, metavar="S",
                   help="also J̄₁, J̄₂ and the errors over scenario time from S s (e.g. the learner's switch)")
    i.add_argument("--to", dest="end", type=float, metavar="S", help="... to S s (default: the end)")
    r = sub.add_parser("relearn", help="re-run the flight's learners offline on the logged data")
    r.add_argument("log")
    r.add_argument("--solver", choices=("r3f2", "ls", "gd"), help="another solver on the same data")
    r.add_argument("--vehicle", metavar="FILE", help="believe this vehicle file instead of the one the log carries")
    r.add_argument("--json", metavar="FILE")
    tr = sub.add_parser("truth", help="the estimator and the learner judged against the vehicle's ground truth "
                                      "(a log flown with uav-ctl --log-stream HIL_STATE_QUATERNION)")
    tr.add_argument("log")
    tr.add_argument("--no-relearn", action="store_true",
                    help="skip re-running the position learner on the truth's signals (twice a relearn's time)")
    tr.add_argument("--json", metavar="FILE")
    tl = sub.add_parser("to-tlog", help="MCAP -> .tlog")
    tl.add_argument("log")
    tl.add_argument("out")
    ft = sub.add_parser("from-tlog", help=".tlog -> MCAP")
    ft.add_argument("tlog")
    ft.add_argument("out")
    se = sub.add_parser("send", help="re-send the vehicle's logged MAVLink stream at recorded timing")
    se.add_argument("log")
    se.add_argument("--to", required=True, metavar="HOST:PORT")
    se.add_argument("--speed", type=positive, default=1.0, help="replay speed factor (default 1)")
    args = p.parse_args(argv)
    try:
        if args.cmd == "to-tlog":
            print(f"uav-replay: wrote {to_tlog(args.log, args.out)} frames to {args.out}")
            return 0
        if args.cmd == "from-tlog":
            print(f"uav-replay: wrote {from_tlog(args.tlog, args.out)} frames to {args.out}")
            return 0
        if args.cmd == "send":
            print(f"uav-replay: sent {send(args.log, args.to, args.speed)} frames to {args.to}")
            return 0
        if args.recover:
            res = recover(*args.recover)
            print(f"uav-replay: recovered {res['recovered_messages']} messages into {res['out']} ({res['end']})")
            return 0
        if args.cmd == "relearn":
            if args.json:
                check_writable(args.json, "--json")
            d = relearn(args.log, args.solver, args.vehicle)
            for g in ("position", "attitude"):
                rep = d[g]
                err = rep.get("error_vs_nominal", {})
                same = {True: "identical to the flight, bit for bit", False: "DIFFERENT from the flight",
                        None: "(another solver)"}[rep["identical_to_flight"]]
                ident = ""
                if "error_vs_identified" in rep:
                    fits = "/".join(f"{f:.0%}" for f in rep["identified"]["fits"])
                    axes = "/".join(f"{e:.1%}" for e in rep["error_vs_identified"]["P_per_axis"])
                    ident = (f", {rep['error_vs_identified']['P']:.3%} from the GARE of the linear model identified "
                             f"from its data (per axis {axes}; the model's residual per axis {fits})")
                print(f"{rep['status_text']} [{rep['v_estimate']}]; P {err.get('P', float('nan')):.3%} from the "
                      f"nominal model's GARE{ident}; {same}")
            if args.json:
                Path(args.json).write_text(json.dumps(d, indent=1))
            return 0
        if args.cmd == "truth":
            from tools.estimator_truth import describe, truth_report

            if args.json:
                check_writable(args.json, "--json")
            rep = truth_report(args.log, relearn_on_truth=not args.no_relearn)
            print("\n".join(describe(rep)))
            if args.json:
                Path(args.json).write_text(json.dumps(rep, indent=1))
            return 0
        if args.cmd == "info":
            d = info(args.log)
            if args.start is not None or args.end is not None:
                d["window"] = window_costs(args.log, args.start or 0.0, args.end)
            if args.json:
                print(json.dumps(d, indent=1))
            else:
                print(f"{d['file']}: {d['duration_s']:.1f} s, {d['messages']} messages, {d['ticks']} controller ticks "
                      f"every {d['tick_period_ms']} ms, {d['dropouts']} dropouts (longest {d['longest_dropout_ms']} ms)")
                for topic, n in d["channels"].items():
                    print(f"  {n:8d}  {topic}")
                s = d["metadata"].get("summary", {})
                if s:
                    print(f"  J1 = {s.get('J1')}  J2 = {s.get('J2')}  ticks = {s.get('ticks')}")
                w = d.get("window")
                if w:
                    print(f"  from {w['from_s']:.2f} s to {w['to_s']:.2f} s ({w['ticks']} ticks): J1 = {w['J1']:.4f}  "
                          f"J2 = {w['J2']:.5f}  RMS position error {w['rms_pos']:.3f} m")
            return 0
    except INPUT_ERRORS as exc:
        return fail("uav-replay", exc)
    p.print_help()
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
