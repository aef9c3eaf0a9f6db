"""``uav-bench``: timing, side by side in one run, JSON out. Never part of the pass/fail tests.

``uav-bench sitl``: physics in process for both plants (compiled RK4 at 1 kHz, and a plain numpy
RK4 of the paper model as the reference), and lockstep control periods per second over UDP between
a ``uav-sitl`` process and a minimal pymavlink client, with where the time goes, each run beside the
bare pymavlink ping-pong measured just before and after it (``tools/mavlink_ceiling.py``): the loop
issue's ceiling (both sides sleeping while they wait), and beside it the same ping-pong busy-polling.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sitl_sim.link import free_udp_port
from tools.cli_errors import check_writable, count, fail, positive


def _physics(model: str, seconds: float) -> dict:
    from sitl_sim.disturbance import PaperDisturbance
    from sitl_sim.plant import ActuatorCommand, ActuatorMode, InitialState, make_plant
    from sitl_sim.vehicle import load_vehicle

    v = load_vehicle()
    plant = make_plant(model, v, ground=False)
    plant.reset(InitialState(position=(0.0, 0.0, 10.0), euler=(0.1, -0.1, 0.3)))
    mode = ActuatorMode.DIRECT if model == "paper" else ActuatorMode.ATTITUDE
    cmd = ActuatorCommand(mode, thrust=v.body.mass * v.body.gravity, torque=np.array([0.01, -0.01, 0.0]))
    d = PaperDisturbance()
    plant.advance(0.01, cmd, d, 20.0)  # compile / load the cache outside the timing
    n = int(round(seconds / 0.01))
    t0 = time.perf_counter()
    for k in range(n):
        plant.advance(0.01, cmd, d, 20.0 + 0.01 * k)
    wall = time.perf_counter() - t0
    return {
        "model": model,
        "integrator": "RK4, compiled (numba), 1 kHz",
        "sim_s": n * 0.01,
        "wall_s": wall,
        "physics_steps_per_s": n * 10 / wall,
        "realtime_factor": n * 0.01 / wall,
    }


def _numpy_rk4_paper(seconds: float) -> dict:
    """A plain numpy RK4 of SPEC §2 eq. (1) at 1 kHz: what the compiled kernel is compared against."""
    from controller.frames import euler_to_rotation
    from sitl_sim.vehicle import load_vehicle

    b = load_vehicle().body
    m, g = b.mass, b.gravity
    J, Kz, Kt = np.array(b.inertia), np.array(b.drag_translational), np.array(b.drag_rotational)
    F, u2 = m * g, np.array([0.01, -0.01, 0.0])
    ez = np.array([0.0, 0.0, 1.0])

    def f(x: np.ndarray) -> np.ndarray:
        R = euler_to_rotation(x[6:9])
        acc = (R[:, 2] * F - Kz * x[3:6]) / m - g * ez
        return np.concatenate([x[3:6], acc, x[9:12], (-Kt * x[9:12] + u2) / J])

    x = np.concatenate([[0, 0, 10, 0, 0, 0], [0.1, -0.1, 0.3], [0, 0, 0]]).astype(float)
    h, n = 1e-3, int(round(seconds * 1000))
    t0 = time.perf_counter()
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    wall = time.perf_counter() - t0
    return {"model": "paper", "integrator": "RK4, plain numpy, 1 kHz", "sim_s": seconds, "wall_s": wall,
            "physics_steps_per_s": n / wall, "realtime_factor": seconds / wall}



def _lockstep(model: str, steps: int) -> dict:
    """uav-sitl --lockstep (paper scenario, armed in OFFBOARD, attitude setpoints through the vehicle's
    rate loop, the disturbance on) in its own process vs a minimal pymavlink client answering every step."""
    from pymavlink.dialects.v20 import common as m2

    vport, cport = free_udp_port(), free_udp_port()
    exe = Path(sys.executable).parent / "uav-sitl"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "tools.sitl_cli"]
    with tempfile.TemporaryDirectory() as tmp:
        summary_path = Path(tmp) / "summary.json"
        proc = subprocess.Popen(
            cmd + ["--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}", "--model", model,
                   "--scenario", "paper", "--lockstep", "--quiet", "--summary-json", str(summary_path)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", cport))
        sock.settimeout(20.0)
        mav = m2.MAVLink(None, 245, 191)
        client_s = 0.0
        answered = 0
        t_start = None
        try:
            while answered < steps:
                data, _ = sock.recvfrom(65535)
                c0 = time.perf_counter()
                for msg in mav.parse_buffer(data) or []:
                    if msg.get_msgId() == m2.MAVLINK_MSG_ID_HIGHRES_IMU:  # the last message of a step
                        t_ms = msg.time_usec // 1000
                        out = [m2.MAVLink_set_attitude_target_message(t_ms, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)]
                        if answered == 120:  # streamed 1.2 s: OFFBOARD, then arm (the paper scenario starts)
                            out.insert(0, m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
                        if answered == 121:
                            out.insert(0, m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
                        for o in out:
                            buf = o.pack(mav)
                            mav.seq = (mav.seq + 1) % 256
                            sock.sendto(buf, ("127.0.0.1", vport))
                        answered += 1
                        if answered == 200:  # warm-up done (imports, caches, arming)
                            t_start = time.perf_counter()
                            client_s = 0.0
                client_s += time.perf_counter() - c0
            wall = time.perf_counter() - (t_start or time.perf_counter())
        finally:
            sock.close()
            proc.terminate()
            _, err = proc.communicate(timeout=20)
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    timed = steps - 200
    prof = summary.get("profile", {})
    n_total = max(summary.get("steps", steps), 1)
    per_step = {k: v / n_total * 1e3 for k, v in prof.items()}
    return {
        "model": model,
        "control_periods": timed,
        "wall_s": wall,
        "control_periods_per_s": timed / wall,
        "realtime_factor": timed * 0.01 / wall,
        "lockstep_timeouts": summary.get("lockstep_timeouts"),
        "where_the_time_goes_ms_per_period": {
            "sitl_physics": per_step.get("physics_s"),
            "sitl_telemetry_encode_send": per_step.get("telemetry_s"),
            "sitl_input_poll_decode": per_step.get("input_s"),
            "client_decode_encode_send": client_s / timed * 1e3,
            "total_wall": wall / timed * 1e3,
        },
    }


def _median_of(runs: list[dict], key: str) -> dict:
    """The run with the median ``key`` (so its breakdown belongs to it), plus every run's figure."""
    ordered = sorted(runs, key=lambda r: r[key])
    out = dict(ordered[len(ordered) // 2])
    out[f"{key}_all_runs"] = [r[key] for r in runs]
    return out


def _flanked(run):  # noqa: ANN001, ANN202 - run() -> its result
    """``run()`` between bare pymavlink ping-pongs (tools/mavlink_ceiling.py): its result, and the round
    trips per second just before and just after it, sleeping (the ceiling) and busy-polling."""
    from tools.mavlink_ceiling import ping_pong

    def both() -> tuple[float, float]:
        return ping_pong()["round_trips_per_s"], ping_pong(busy_poll=True)["round_trips_per_s"]

    before = both()
    result = run()
    after = both()
    return result, {"sleep": [before[0], after[0]], "busy_poll": [before[1], after[1]]}


def _beside(rate: float, pongs: dict) -> dict:
    """``rate`` [per s] beside the ping-pongs around it: each pair and the fraction of its mean."""
    return {"ceiling_round_trips_per_s": pongs["sleep"], "fraction_of_ceiling": rate / float(np.mean(pongs["sleep"])),
            "busy_poll_round_trips_per_s": pongs["busy_poll"],
            "fraction_of_busy_poll_ping_pong": rate / float(np.mean(pongs["busy_poll"]))}


def _beside_the_ceiling(model: str, steps: int) -> dict:
    """One lockstep run beside the ceiling; its control periods per second as a fraction of the mean of
    the two ping-pongs around it (and of the two busy-polling ones)."""
    r, pongs = _flanked(lambda: _lockstep(model, steps))
    return dict(r, **_beside(r["control_periods_per_s"], pongs))


def bench_sitl(seconds: float, steps: int, repeat: int) -> dict:
    out: dict = {"benchmark": "sitl", "repeat": repeat, "statistic": "median of the repeats",
                 "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()}}
    print(f"physics in process ({repeat} runs each) ...", file=sys.stderr, flush=True)
    phys = [
        _median_of([_physics("paper", seconds) for _ in range(repeat)], "realtime_factor"),
        _median_of([_physics("rigid", seconds) for _ in range(repeat)], "realtime_factor"),
        _median_of([_numpy_rk4_paper(min(seconds, 5.0)) for _ in range(repeat)], "realtime_factor"),
    ]
    out["physics"] = phys
    out["ratio_compiled_vs_numpy_paper"] = phys[0]["realtime_factor"] / phys[2]["realtime_factor"]
    print(f"lockstep over UDP ({repeat} runs each), each beside the pymavlink ping-pong ceiling ...", file=sys.stderr, flush=True)
    out["lockstep_udp"] = [
        _median_of([_beside_the_ceiling(model, steps) for _ in range(repeat)], "realtime_factor") for model in ("paper", "rigid")
    ]
    out["targets"] = {
        "paper_physics_realtime_factor_min": 100.0,
        "lockstep_udp_realtime_factor_min": 20.0,
        "met": phys[0]["realtime_factor"] >= 100.0 and all(r["realtime_factor"] >= 20.0 for r in out["lockstep_udp"]),
    }
    return out


def bench_learner(repeat: int, duration: float = 150.0) -> dict:
    """R3F2 update per window vs batch LS re-solve as the data grow; the control tick; a ``duration``-s
    flight (the paper's 150 s by default; the targets are for that flight)."""
    from controller.games import NominalModel
    from controller.learning.solvers import R3F2
    from controller.reference import FigureEight
    from controller.tracking import ControllerConfig, GameTheoreticController
    from sitl_sim.vehicle import load_vehicle
    from tools.harness import fly

    rng = np.random.default_rng(0)
    n = 57
    growth = []
    for N in (100, 1000, 10000):
        Xi, C = rng.normal(size=(N, n)), rng.normal(size=N)
        r = R3F2()
        r.reset(n)
        r.fit(Xi[:-200], C[:-200])  # a data set of N windows so far...
        t0 = time.perf_counter()
        for i in range(N - 200, N):  # ...then each new window: one recursive update
            r.update(Xi[i], float(C[i]))
        r3f2_s = (time.perf_counter() - t0) / 200
        reps = max(3, int(2000 / N))
        t0 = time.perf_counter()
        for _ in range(reps):  # batch LS must re-solve everything for each new window
            np.linalg.lstsq(Xi, C, rcond=None)
        ls_s = (time.perf_counter() - t0) / reps
        growth.append({"windows": N, "r3f2_update_us": r3f2_s * 1e6, "ls_resolve_us": ls_s * 1e6,
                       "ratio_ls_over_r3f2": ls_s / r3f2_s})
        print(f"  {N:6d} windows: R3F2 update {r3f2_s * 1e6:8.1f} µs, LS re-solve {ls_s * 1e6:9.1f} µs", file=sys.stderr)
    v = load_vehicle()
    flights = []
    for variant in ("r3f2-irl", "r3f2-irl-ff"):
        runs = []
        for _ in range(repeat):
            ff = variant.endswith("-ff")
            cfg = ControllerConfig(thrust_max=v.thrust_max, torque_max=tuple(v.torque_max), feedforward=ff, compensate=ff)
            ctrl = GameTheoreticController(NominalModel.from_vehicle(v), FigureEight(), cfg)
            log = fly(ctrl, duration=duration, vehicle=v)
            ticks = log.tick_s * 1e6
            learning = ~log.learned.all(axis=1)
            runs.append({
                "flight_wall_s": log.wall_s,
                "tick_median_us": float(np.median(ticks)),
                "tick_p99_us": float(np.percentile(ticks, 99)),
                "tick_max_us": float(ticks.max()),
                "tick_median_while_learning_us": float(np.median(ticks[learning])) if learning.any() else None,
                "tick_p99_while_learning_us": float(np.percentile(ticks[learning], 99)) if learning.any() else None,
            })
        runs.sort(key=lambda r: r["flight_wall_s"])
        best = dict(runs[len(runs) // 2], controller=variant, flight_wall_s_all_runs=[r["flight_wall_s"] for r in runs])
        flights.append(best)
        print(f"  {variant}: {duration:g}-s flight {best['flight_wall_s']:.2f} s wall, tick median {best['tick_median_us']:.0f} µs,"
              f" p99 {best['tick_p99_us']:.0f} µs", file=sys.stderr)
    return {
        "benchmark": "learner", "repeat": repeat, "flight_duration_s": duration,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "update_vs_resolve": growth,
        "flights": flights,
        "targets": {"tick_median_us_max": 200.0, "tick_p99_us_max": 1000.0, "flight_wall_s_max": 3.0,
                    "met": all(f["tick_median_us"] <= 200 and f["tick_p99_us"] <= 1000 and f["flight_wall_s"] <= 3.0
                               for f in flights)},
    }


def bench_loop(duration: float, repeat: int) -> dict:
    """uav-fly (two processes, lockstep): wall from launch to summary, and the companion's
    telemetry-to-setpoint latency over loopback — without logs and Zenoh, and with both (the default).
    Each flight is flanked by the bare pymavlink ping-pong (``tools/mavlink_ceiling.py``) measured just
    before and just after it, and reported as a fraction of their mean: the machine's speed drifts
    within minutes, a ratio of neighbours does not. The targets are the loop issue's, on its ceiling (the
    ping-pong sleeping while it waits); the same ping-pong busy-polling is reported beside it."""
    out = {}
    for variant, extra in (("bare", ["--no-log", "--no-zenoh"]), ("mcap+zenoh", [])):
        out[variant] = _loop_runs(duration, repeat, extra)
    med = out["bare"]
    return {"benchmark": "loop", "duration_s": duration, "repeat": repeat, "lockstep": med, "variants": out,
            "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
            "targets": {"latency_p99_ms_max": 1.0, "wall_s_max_150s_flight": 15.0, "fraction_of_ceiling_bare_min": 0.6,
                        "fraction_of_ceiling_logged_min": 0.5,
                        "met": med["latency_p99_ms"] <= 1.0 and (duration != 150.0 or med["wall_s_launch_to_summary"] <= 15.0)
                        and med["fraction_of_ceiling"] >= 0.6 and out["mcap+zenoh"]["fraction_of_ceiling"] >= 0.5}}


def _timed_run(cmd: list[str]) -> float:
    """Run ``cmd`` (quiet, must succeed); its wall time [s]."""
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)
    return time.perf_counter() - t0


def _loop_runs(duration: float, repeat: int, extra: list[str]) -> dict:
    runs = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "fly.json"
            exe = Path(sys.executable).parent / "uav-fly"
            cmd = ([str(exe)] if exe.exists() else [sys.executable, "-m", "tools.fly_cli"]) + [
                "--quiet", "--duration", f"{duration:g}", "--json", str(out), *extra]
            if not extra:
                cmd += ["--log", str(Path(tmp) / "flight.mcap")]
            wall, pongs = _flanked(lambda: _timed_run(cmd))
            d = json.loads(out.read_text())
        ticks_per_s = d["ticks"] / d["flight_wall_s"]  # from the armed tick to the summary
        runs.append({"wall_s_launch_to_summary": wall, "realtime_factor_user_view": duration / wall,
                     "controller_realtime_factor": d["realtime_factor"], "ticks": d["ticks"],
                     "ticks_per_s": ticks_per_s, **_beside(ticks_per_s, pongs),
                     "latency_median_ms": d["tick_latency_ms"]["median"], "latency_p99_ms": d["tick_latency_ms"]["p99"],
                     "J1": d["J1"], "J2": d["J2"]})
        r = runs[-1]
        print(f"  {duration:g}-s flight {' '.join(extra) or '(log + zenoh)'}: {wall:.1f} s wall, {ticks_per_s:.0f} ticks/s "
              f"= {r['fraction_of_ceiling']:.2f} of the ceiling ({'/'.join(f'{v:.0f}' for v in pongs['sleep'])} round trips/s "
              f"before/after), {r['fraction_of_busy_poll_ping_pong']:.2f} of a busy-polling ping-pong "
              f"({'/'.join(f'{v:.0f}' for v in pongs['busy_poll'])}), latency median {r['latency_median_ms']:.3f} ms, "
              f"p99 {r['latency_p99_ms']:.3f} ms", file=sys.stderr)
    runs.sort(key=lambda r: r["wall_s_launch_to_summary"])
    return dict(runs[len(runs) // 2], all_runs_wall_s=[r["wall_s_launch_to_summary"] for r in runs],
                all_runs_fraction_of_ceiling=[r["fraction_of_ceiling"] for r in runs],
                all_runs_fraction_of_busy_poll_ping_pong=[r["fraction_of_busy_poll_ping_pong"] for r in runs])


def bench_telemetry(duration: float) -> dict:
    """The per-tick cost of MCAP logging and Zenoh publishing, with and without, in one run: the same
    in-process flight four times, the companion's telemetry calls timed around each controller tick."""
    import socket as so

    from bridge.mcap_log import ProcessFlightLog
    from bridge.zenoh_telemetry import ZenohSettings, ZenohTelemetry
    from controller import frames
    from controller.factory import make_controller
    from controller.games import NominalModel
    from sitl_sim.vehicle import load_vehicle
    from tools.harness import fly

    v = load_vehicle()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for variant in ("none", "mcap", "zenoh", "mcap+zenoh"):
            ctrl = make_controller("r3f2-irl", NominalModel.from_vehicle(v), thrust_max=v.thrust_max,
                                   torque_max=tuple(v.torque_max))
            log = ProcessFlightLog(Path(tmp) / f"{variant}.mcap", {"bench": variant}) if "mcap" in variant else None
            zt = None
            if "zenoh" in variant:
                with so.socket() as s:
                    s.bind(("127.0.0.1", 0))
                    port = s.getsockname()[1]
                zt = ZenohTelemetry(1, ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"]))
            extra: list[float] = []
            inner = ctrl.tick
            n = [0]

            def tick(tel, inner=inner, log=log, zt=zt, extra=extra, n=n):  # noqa: ANN001, ANN202
                out = inner(tel)
                t0 = time.perf_counter()
                if log is not None:
                    log.tick(out, int(tel.t * 1000), tel.position, frames.euler_to_quaternion(tel.euler), tel.euler)
                    for i, args, worked in ctrl.learner_inputs:
                        log.learner_input(("position", "attitude")[i], args, worked)
                if zt is not None:
                    if n[0] % 10 == 0:
                        zt.tracking(tel.t, out.xi1, out.xi2)
                    if n[0] % 100 == 0:
                        zt.cost(tel.t, 0.0, 0.0)
                        for lr in ctrl.learners:
                            zt.weights(tel.t, lr, ctrl.bases)
                n[0] += 1
                extra.append(time.perf_counter() - t0)
                return out

            ctrl.tick = tick
            flight = fly(ctrl, duration=duration, vehicle=v)
            if log is not None:
                log.close()
            if zt is not None:
                zt.close()
            ex = np.array(extra) * 1e6
            total = flight.tick_s * 1e6
            rows.append({"variant": variant, "telemetry_median_us": float(np.median(ex)),
                         "telemetry_p99_us": float(np.percentile(ex, 99)), "tick_median_us": float(np.median(total)),
                         "tick_p99_us": float(np.percentile(total, 99)), "flight_wall_s": flight.wall_s})
            print(f"  {variant:10s}: telemetry {rows[-1]['telemetry_median_us']:6.1f} µs median, "
                  f"{rows[-1]['telemetry_p99_us']:6.1f} µs p99; whole tick {rows[-1]['tick_median_us']:6.1f} µs median",
                  file=sys.stderr)
    base = rows[0]["tick_median_us"]
    for r in rows:
        r["tick_median_ratio_vs_none"] = r["tick_median_us"] / base
    return {"benchmark": "telemetry", "duration_s": duration, "variants": rows,
            "machine": {"python": platform.python_version(), "cpus": os.cpu_count()}}


def _alternating(items, here, there) -> list[float]:  # noqa: ANN001 - items: flights or sets of them
    """there(x) / here(x) [wall time over wall time] for each item, the two flown one after the other in
    alternating order (here first, then there first, ...): a trend over the items cancels."""
    out = []
    for k, x in enumerate(items):
        if k % 2 == 0:
            a = here(x)
            b = there(x)
        else:
            b = there(x)
            a = here(x)
        out.append(b / a)
    return out


def _campaign_round(todo, warm, meta, workers: tuple[int, ...], pairs: int, blocks: int = 0) -> dict:  # noqa: ANN001
    """One round of ``bench_campaign``: the flights direct in process, then on each cluster size, each
    into a campaign directory claimed with ``meta`` (a CampaignMeta), as ``uav-campaign run`` does; after
    the 1-worker campaign the flights in process again (the block figure's reference is the mean of the
    two blocks in process), then ``pairs`` flights flown alternately in this process and on that cluster;
    after the 2-worker campaign a second 1-worker one (the throughput's reference is the mean of the two);
    and ``blocks`` short campaigns of :data:`BLOCK_FLIGHTS` flights on the 1-worker cluster, each beside the
    same flights in process, in alternating order (the whole engine, queue and part files included, against
    the flying with a drift of seconds, not minutes, between them).

    The engine's overhead is measured so that the machine's drift cancels (on a shared VM a block of
    flights runs 25 % slower than the block a minute before): the campaign's wall time against the
    flights' own wall time inside the workers (what the engine adds around them: tasks, results, part
    files), and a flight in a worker against the same flight in process, in adjacent pairs."""
    from tools.campaign_flight import fly_flight
    from tools.campaign_run import EngineConfig, client_for, run_campaign
    from tools.campaign_store import CampaignDir

    metrics = meta.metrics

    n = len(todo)
    for f in warm:
        fly_flight(f, metrics)
    def in_process(when: str) -> tuple[list[float], float, float]:
        """The flights in this process: each one's wall time, the block's wall and CPU time [s]."""
        t0, c0 = time.perf_counter(), time.process_time()
        walls = [fly_flight(f, metrics)["wall_s"] for f in todo]
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"  direct, in process{when}: {n} flights in {wall:.1f} s", file=sys.stderr, flush=True)
        return walls, wall, cpu

    def campaign(w: int, after: bool = False) -> dict:
        """The flights as a campaign on a LocalCluster of ``w`` workers; after the first 1-worker one the
        flights in process again and the adjacent pairs (``after``: a second 1-worker campaign, alone)."""
        nonlocal after_s, after_cpu
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            with client_for(EngineConfig(workers=w)) as client:
                start_s = time.perf_counter() - t0
                for f in warm:  # imports, kernels, a process's first flights (slower: see bench_campaign)
                    client.gather([client.submit(fly_flight, f, metrics, workers=[a], pure=False)
                                   for a in client.scheduler_info()["workers"]])
                store = CampaignDir(tmp)
                store.claim(meta)
                cpu0 = sum(client.run(time.process_time).values())
                t1, c1 = time.perf_counter(), time.process_time()
                out = run_campaign(store, todo, metrics, client, EngineConfig(workers=w), progress_to=None)
                wall, client_cpu = time.perf_counter() - t1, time.process_time() - c1
                workers_cpu = sum(client.run(time.process_time).values()) - cpu0
                rows = store.read()
                done, flying = rows.num_rows, float(sum(rows.column("wall_s").to_pylist()))
                store.release()
                if out.flown != n or done != n:
                    raise RuntimeError(f"uav-bench campaign: {w} worker(s) flew {out.flown} of {n} flights and the "
                                       f"store holds {done} rows; the campaign engine lost flights")
                if w == 1 and not after:  # the same flights in process again, right after: the block's reference is
                    # the mean of the blocks before and after it, so that the machine's drift over the minutes cancels
                    _, after_s, after_cpu = in_process(", after the 1-worker campaign")

                    def here(f):  # noqa: ANN001, ANN202
                        return fly_flight(f, metrics)["wall_s"]

                    def there(f):  # noqa: ANN001, ANN202
                        return client.submit(fly_flight, f, metrics, pure=False).result()["wall_s"]

                    paired.extend(_alternating(todo[:pairs], here, there))

                    def block_here(fl):  # noqa: ANN001, ANN202
                        t0 = time.perf_counter()
                        for f in fl:
                            fly_flight(f, metrics)
                        return time.perf_counter() - t0

                    def block_there(fl):  # noqa: ANN001, ANN202
                        with tempfile.TemporaryDirectory() as tmp2:
                            st = CampaignDir(tmp2)
                            st.claim(meta)
                            t0 = time.perf_counter()
                            o = run_campaign(st, fl, metrics, client, EngineConfig(workers=1), progress_to=None)
                            wall = time.perf_counter() - t0
                            st.release()
                        if o.flown != len(fl):
                            raise RuntimeError(f"uav-bench campaign: a block campaign flew {o.flown} of {len(fl)} "
                                               "flights; the campaign engine lost flights")
                        return wall

                    size = min(BLOCK_FLIGHTS, n)
                    sets = [tuple(todo[(k * size + j) % n] for j in range(size)) for k in range(blocks)]
                    interleaved.extend(_alternating(sets, block_here, block_there))
        run = {"workers": w, "cluster_start_s": start_s, "campaign_wall_s": wall, "wall_per_flight_s": wall / n,
               "flights_per_min": n / wall * 60.0, "flying_wall_s_in_workers": flying,
               "engine_overhead_vs_flying": wall * w / flying - 1.0,
               "cpu_s_workers": workers_cpu, "cpu_s_client": client_cpu}
        print(f"  {w} worker(s){', again' if after else ''}: {n} flights in {wall:.1f} s "
              f"({run['flights_per_min']:.1f} flights/min), {100 * run['engine_overhead_vs_flying']:.1f} % beyond "
              f"the flying, cluster start-up {start_s:.1f} s", file=sys.stderr, flush=True)
        return run

    direct, direct_s, direct_cpu = in_process("")
    after_s = after_cpu = 0.0
    paired: list[float] = []
    interleaved: list[float] = []
    runs = [campaign(w) for w in workers]
    # the throughput's reference: the 1-worker campaign before and after the 2-worker one (their mean: a drift
    # that is linear over those minutes cancels, as for the block figure)
    again = campaign(1, after=True) if 1 in workers and 2 in workers else None
    by = {r["workers"]: r for r in runs}
    in_worker = float(np.median(paired)) if paired else None
    if paired:
        print(f"  a flight in the worker over the same flight in process: {in_worker:.3f} (median of {len(paired)} "
              f"adjacent pairs)", file=sys.stderr, flush=True)
    blocked = float(np.median(interleaved)) - 1.0 if interleaved else None
    if interleaved:
        print(f"  a {min(BLOCK_FLIGHTS, n)}-flight campaign on 1 worker over the same flights in process: "
              f"{100 * blocked:+.1f} % (median of {len(interleaved)} adjacent blocks)", file=sys.stderr, flush=True)
    overhead = ((1.0 + by[1]["engine_overhead_vs_flying"]) * in_worker - 1.0) if 1 in by and paired else None
    return {"load_average_1_min_before": os.getloadavg()[0],
            "direct_in_process": {"wall_s": direct_s, "cpu_s": direct_cpu, "flights_per_min": n / direct_s * 60.0,
                                  "flight_wall_s_all": direct},
            "direct_in_process_after": ({"wall_s": after_s, "cpu_s": after_cpu} if 1 in by else None),
            "local_cluster": runs,
            "local_cluster_1_worker_after_2": again,
            "throughput_ratio_2_vs_1_workers": (0.5 * (by[1]["campaign_wall_s"] + again["campaign_wall_s"])
                                                / by[2]["campaign_wall_s"] if again is not None else None),
            # the same against the 1-worker campaign before the 2-worker one alone (the figure of 2026-12-25 and
            # earlier)
            "throughput_ratio_2_vs_1_workers_before": (by[2]["flights_per_min"] / by[1]["flights_per_min"]
                                                       if again is not None else None),
            "flight_in_worker_over_in_process_pairs": paired,
            "flight_in_worker_over_in_process": in_worker,
            # the campaign on 1 worker against the same flights in process: the engine's part (beyond the flying,
            # same run) times the flight's own slow-down in a worker (adjacent pairs)
            "engine_overhead_1_worker_vs_direct": overhead,
            # the block figure: the 1-worker campaign against the same flights in process just before and just after
            # it (their mean: a drift that is linear over those minutes cancels)
            "block_overhead_1_worker_vs_direct": (by[1]["campaign_wall_s"] / (0.5 * (direct_s + after_s)) - 1.0
                                                  if 1 in by else None),
            # short campaigns on the 1-worker cluster against the same flights in process beside each
            "interleaved_blocks_campaign_over_in_process": interleaved,
            "block_overhead_interleaved": blocked,
            # the same against the block before alone (the figure of 2026-12-25 and earlier)
            "block_overhead_1_worker_vs_direct_before": by[1]["campaign_wall_s"] / direct_s - 1.0 if 1 in by else None,
            # the workers' and the client's CPU time against the direct flights': what the engine costs a core
            "engine_cpu_overhead_1_worker_vs_direct": ((by[1]["cpu_s_workers"] + by[1]["cpu_s_client"])
                                                       / (0.5 * (direct_cpu + after_cpu)) - 1.0 if 1 in by else None)}


#: flights in each of the short campaigns that ``uav-bench campaign --blocks`` interleaves with the same flights in process
BLOCK_FLIGHTS = 4


def bench_campaign(flights: int, duration: float, workers: tuple[int, ...], repeat: int, pairs: int = 8,
                   warm_flights: int = 4, blocks: int = 6) -> dict:
    """uav-campaign's engine: the same ``flights`` flights (r3f2-irl-ff, ``duration`` s, mass and inertia
    drawn ±20 %) flown directly in this process, then on a LocalCluster of each number of ``workers``
    (the real engine: tasks, Parquet part files), ``repeat`` rounds; each figure is the median of the
    rounds' (a round's ratio and overhead compare runs of the same round). This process and each worker
    fly ``warm_flights`` other flights first: imports and compiled kernels loaded, and a fresh process's
    first flights are slower (a new worker's first 8 flights of 30 s ran 6-14 % slower than the same
    flights in this process, warmed by 8 they ran 1.3-1.4 % slower; 2026-12-25, this project's 2-core
    VM); the cluster's start-up is reported apart. The
    overhead is the engine's part beyond the flying times a flight's slow-down in a worker, from
    ``pairs`` adjacent flights per round, and ``blocks`` short campaigns beside the same flights in process
    (see ``_campaign_round``)."""
    import tomllib

    from tools.campaign_spec import parse_campaign
    from tools.campaign_store import CampaignMeta

    def toml(first: int, n: int) -> str:
        return (f'[campaign]\nname = "bench"\nduration = {duration!r}\nmetrics = ["J1", "J2"]\n[factors]\n'
                f'controller = "r3f2-irl-ff"\nmass_scale = {{uniform = [0.8, 1.2]}}\n'
                f'inertia_scale = {{uniform = [0.8, 1.2]}}\nseed = {{first = {first}, count = {n}}}\n')

    text = toml(0, flights)
    camp = parse_campaign(tomllib.loads(text), "uav-bench campaign")
    todo, warm = camp.plan(), parse_campaign(tomllib.loads(toml(10_000, warm_flights)), "uav-bench campaign").plan()
    meta = CampaignMeta(camp.name, "<uav-bench campaign>", text, camp.duration, camp.metrics, tuple(f.id for f in todo))
    load = os.getloadavg()
    rounds = []
    for k in range(repeat):
        print(f"round {k + 1}/{repeat} ...", file=sys.stderr, flush=True)
        rounds.append(_campaign_round(todo, warm, meta, workers, min(pairs, flights), blocks))

    def median(key: str) -> float | None:
        xs = [r[key] for r in rounds if r[key] is not None]
        return float(np.median(xs)) if xs else None

    ratio, overhead = median("throughput_ratio_2_vs_1_workers"), median("engine_overhead_1_worker_vs_direct")
    return {
        "benchmark": "campaign", "flights": flights, "flight_duration_s": duration, "controller": todo[0].case.controller,
        "repeat": repeat, "warm_flights": warm_flights, "statistic": "median of the rounds",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                    "load_average_1_5_15_min_before": list(load), "load_average_1_5_15_min_after": list(os.getloadavg())},
        "throughput_ratio_2_vs_1_workers": ratio,
        "throughput_ratio_2_vs_1_workers_before": median("throughput_ratio_2_vs_1_workers_before"),
        "engine_overhead_1_worker_vs_direct": overhead,
        "engine_cpu_overhead_1_worker_vs_direct": median("engine_cpu_overhead_1_worker_vs_direct"),
        "block_overhead_1_worker_vs_direct": median("block_overhead_1_worker_vs_direct"),
        "block_overhead_1_worker_vs_direct_before": median("block_overhead_1_worker_vs_direct_before"),
        "block_overhead_interleaved": median("block_overhead_interleaved"),
        "flight_in_worker_over_in_process": median("flight_in_worker_over_in_process"),
        "engine_overhead_vs_flying": {f"{w}_workers": float(np.median([x["engine_overhead_vs_flying"] for r in rounds
                                                                     for x in r["local_cluster"] if x["workers"] == w]))
                                      for w in workers},
        "flights_per_min": {"direct": float(np.median([r["direct_in_process"]["flights_per_min"] for r in rounds])),
                            **{f"{w}_workers": float(np.median([x["flights_per_min"] for r in rounds
                                                               for x in r["local_cluster"] if x["workers"] == w]))
                               for w in workers}},
        "rounds": rounds,
        "targets": {"throughput_ratio_2_vs_1_min": 1.8, "engine_overhead_max": 0.05,
                    "met": (ratio is None or ratio >= 1.8) and (overhead is None or overhead <= 0.05)},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-bench", description="Benchmarks (JSON on stdout or --json FILE).")
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("sitl", help="physics in process and lockstep over UDP")
    s.add_argument("--seconds", type=positive, default=30.0, help="simulated seconds per in-process run (default 30)")
    s.add_argument("--steps", type=int, default=3000, help="lockstep control periods over UDP (default 3000)")
    s.add_argument("--repeat", type=count, default=3, help="runs of each measurement; the median is reported (default 3)")
    s.add_argument("--json", metavar="FILE", help="write the result here as well")
    lp = sub.add_parser("learner", help="R3F2 vs LS as data grow, the control tick, a 150-s in-process flight")
    lp.add_argument("--repeat", type=count, default=3, help="flights per variant; the median is reported (default 3)")
    lp.add_argument("--duration", type=positive, default=150.0, help="simulated seconds per flight (default 150)")
    lp.add_argument("--json", metavar="FILE", help="write the result here as well")
    lo = sub.add_parser("loop", help="uav-fly lockstep: wall from launch to summary, tick latency")
    lo.add_argument("--duration", type=positive, default=150.0, help="scenario seconds (default 150)")
    lo.add_argument("--repeat", type=count, default=1)
    lo.add_argument("--json", metavar="FILE", help="write the result here as well")
    te = sub.add_parser("telemetry", help="per-tick cost of MCAP logging and Zenoh publishing, with and without")
    te.add_argument("--duration", type=positive, default=150.0)
    te.add_argument("--json", metavar="FILE", help="write the result here as well")
    ca = sub.add_parser("campaign", help="uav-campaign's engine: 1 vs 2 workers, overhead vs in process, flights/min")
    ca.add_argument("--flights", type=count, default=16, help="flights per run (default 16)")
    ca.add_argument("--duration", type=positive, default=30.0, help="simulated seconds per flight (default 30)")
    ca.add_argument("--workers", default="1,2", metavar="N[,N]",
                    help="local cluster sizes to fly them on (default 1,2: the ratio and the overhead need 1 and 2)")
    ca.add_argument("--repeat", type=count, default=3, help="rounds; the median is reported (default 3)")
    ca.add_argument("--warm", type=count, default=4,
                    help="flights this process and each worker fly before the timing (default 4)")
    ca.add_argument("--pairs", type=count, default=8,
                    help="flights per round flown alternately in process and in a worker (default 8)")
    ca.add_argument("--blocks", type=count, default=6,
                    help=f"short campaigns of {BLOCK_FLIGHTS} flights per round, each beside the same flights in "
                         "process, in alternating order (default 6)")
    ca.add_argument("--json", metavar="FILE", help="write the result here as well")
    args = p.parse_args(argv)
    if args.what == "campaign":
        try:
            sizes = tuple(int(x) for x in args.workers.split(","))
            if not sizes or min(sizes) < 1:
                raise ValueError
        except ValueError:
            p.error(f"--workers: expected whole numbers >= 1 separated by commas, got {args.workers!r}")
    if args.json:
        try:  # fail now, not after minutes of measuring
            check_writable(args.json, "--json")
        except OSError as exc:
            return fail("uav-bench", exc)
    if args.what == "campaign":
        result = bench_campaign(args.flights, args.duration, sizes, args.repeat, args.pairs, args.warm, args.blocks)
    elif args.what == "telemetry":
        result = bench_telemetry(args.duration)
    elif args.what == "loop":
        result = bench_loop(args.duration, max(1, args.repeat))
    elif args.what == "learner":
        if args.repeat < 1:
            p.error("--repeat must be >= 1")
        result = bench_learner(args.repeat, args.duration)
    else:
        if not args.seconds > 0 or args.steps <= 300 or args.repeat < 1:
            p.error("--seconds must be > 0, --steps > 300 and --repeat >= 1")
        result = bench_sitl(args.seconds, args.steps, args.repeat)
    text = json.dumps(result, indent=2, default=lambda o: None if isinstance(o, float) and math.isnan(o) else o)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
