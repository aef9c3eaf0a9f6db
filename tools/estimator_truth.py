"""A flight judged against its vehicle's ground truth: how large the estimator's errors were beside the
motion the learner had to see, and what the learner's P is worth against the game of a model identified
from the truth. Evaluation only: nothing here reaches a controller.

The truth is HIL_STATE_QUATERNION in the flight's log (``uav-ctl --log-stream HIL_STATE_QUATERNION``): PX4
SIH sends its simulator's state in it (and so does our SITL's PX4 personality). PX4 leaves its time_usec
at 0, so each truth sample is put on the vehicle's clock by the arrival of LOCAL_POSITION_NED beside it
(the same link, the same path: arrival times mapped to time_boot_ms).

Units SI, frames as the learner's (ENU); the truth arrives NED and is turned by :mod:`controller.frames`.
"""

from __future__ import annotations

import json

import numpy as np

from bridge.mcap_log import LogReadError, read_log
from controller import frames

#: [Hz] the edges of the bands the errors are reported in (the figure eight lives below 0.3 Hz)
BANDS = (0.0, 0.05, 0.3, 1.2, 5.0)
#: [s] the identified model's unknown input: a constant and a trend of its own in blocks of this length
BLOCK = 2.0
#: samples per run of the identification (0.25 s at 100 Hz): the truth's velocity comes in whole cm/s, whose
#: steps over a 0.1-s run leave ~15 % of a perfect estimator's flight unexplained (5-8 % over 0.25 s)
CHUNK = 25


def _series(path: str) -> dict:
    topics = ["/mavlink/in/HIL_STATE_QUATERNION", "/mavlink/in/LOCAL_POSITION_NED", "/controller/tick",
              "/learner/position/input", "/learner/position/iteration"]
    out: dict[str, list] = {k: [] for k in topics}
    with read_log(path) as reader:
        for _, channel, message in reader.iter_messages(topics=topics):
            d = json.loads(message.data)
            d["_arrival"] = message.log_time * 1e-9
            out[channel.topic].append(d)
    if not out["/mavlink/in/HIL_STATE_QUATERNION"]:
        raise LogReadError(f"log {path} has no ground truth (HIL_STATE_QUATERNION): fly with uav-ctl --log-stream "
                           "HIL_STATE_QUATERNION --log FILE.mcap against PX4 SIH or uav-sitl --firmware px4")
    if len(out["/learner/position/input"]) < 1000:
        raise LogReadError(f"log {path} has fewer than 1000 position-learner samples: fly longer, with learning on")
    return out


def truth_velocity_at(series: dict, boot_s: np.ndarray) -> np.ndarray:
    """The truth's velocity (ENU [m/s]) at vehicle-clock instants ``boot_s`` [s], interpolated."""
    hil, lpos = series["/mavlink/in/HIL_STATE_QUATERNION"], series["/mavlink/in/LOCAL_POSITION_NED"]
    stamped = np.array([d["time_usec"] for d in hil], dtype=float) * 1e-6
    if not np.all(stamped > 0):  # PX4: no stamp; by arrival, through LOCAL_POSITION_NED's arrivals and stamps
        arr = np.array([d["_arrival"] for d in lpos])
        boot = np.array([d["time_boot_ms"] for d in lpos]) * 1e-3
        order = np.argsort(arr, kind="stable")
        stamped = np.interp([d["_arrival"] for d in hil], arr[order], boot[order])
    v_ned = np.array([[d["vx"], d["vy"], d["vz"]] for d in hil], dtype=float) * 1e-2
    order = np.argsort(stamped, kind="stable")
    v = frames.ned_to_enu(v_ned[order])
    return np.stack([np.interp(boot_s, stamped[order], v[:, k]) for k in range(3)], axis=1)


def band_rms(x: np.ndarray, fs: float, bands: tuple[float, ...] = BANDS) -> np.ndarray:
    """RMS of each column of the uniformly sampled ``x`` (N, d) in each band [lo, hi) Hz: (len(bands) - 1, d)."""
    from scipy.signal import welch

    f, S = welch(x - x.mean(axis=0), fs=fs, nperseg=min(len(x), 4096), axis=0)
    df = f[1] - f[0]
    return np.array([np.sqrt(S[(f >= lo) & (f < hi)].sum(axis=0) * df) for lo, hi in zip(bands, bands[1:])])


def truth_report(path: str, after: float = 10.0) -> dict:
    """The velocity the learner flew on against the truth, by band, beside the truth's own motion; the
    position game's model identified from the truth (ÿᵢ = aᵢẏᵢ + bᵢuᵢ + cᵢ(t), c a constant and a trend in
    each block of :data:`BLOCK` s, over runs of :data:`CHUNK` samples from ``after`` s) and the learner's last P against its GARE."""
    from controller.games import Costs
    from controller.gare import relative_error, solve_gare
    from tools.ground_truth import axis_errors, identify_from_learner_inputs

    s = _series(path)
    ticks = s["/controller/tick"]
    tick_t = np.array([d["t"] for d in ticks])
    tick_boot = np.array([d["time_boot_ms"] for d in ticks]) * 1e-3
    rows = [d for d in s["/learner/position/input"] if d["u"]]
    t = np.array([d["t"] for d in rows])
    boot = np.interp(t, tick_t, tick_boot)  # each sample's instant on the vehicle's clock
    flown = np.array([d["yd"] for d in rows])
    truth = truth_velocity_at(s, boot)
    u = np.array([d["u"] for d in rows])
    late = t >= after
    grid = np.arange(t[late][0], t[late][-1], 0.01)  # a uniform 100 Hz grid for the bands
    on = lambda x: np.stack([np.interp(grid, t, x[:, k]) for k in range(3)], axis=1)  # noqa: E731
    err, mot = band_rms(on(flown - truth), 100.0), band_rms(on(truth), 100.0)
    ident = identify_from_learner_inputs(t, truth, u, costs=Costs.paper(), chunk=CHUNK, after=after, block=BLOCK)
    out = {"log": path, "samples": len(t), "from_s": float(t[late][0]),
           "bands_hz": [list(b) for b in zip(BANDS, BANDS[1:])],
           "velocity_error_rms": err.tolist(), "truth_velocity_rms": mot.tolist(),
           "identified": {"A22": np.diag(ident.game.F[3:, 3:]).tolist(), "B": np.diag(ident.game.G[3:]).tolist(),
                          "c": ident.c.tolist(), "fits": ident.fits.tolist(), "block_s": BLOCK,
                          "run_samples": CHUNK}}
    its = s["/learner/position/iteration"]
    if its:
        P = np.array(its[-1]["P"])
        sol = solve_gare(ident.game)
        out["learner"] = {"iteration": its[-1]["iteration"], "P_vs_truth_identified": relative_error(P, sol.P),
                          "P_per_axis": axis_errors(P, sol.P)}
    return out


def describe(rep: dict) -> list[str]:
    """The report as lines for the terminal."""
    lines = [f"{rep['log']}: {rep['samples']} position-learner samples judged against the vehicle's ground truth "
             f"(from {rep['from_s']:.1f} s)",
             "  band [Hz]      velocity flown on - truth, RMS [m/s] (x/y/z)   the truth's own motion [m/s]"]
    for (lo, hi), e, m in zip(rep["bands_hz"], rep["velocity_error_rms"], rep["truth_velocity_rms"]):
        lines.append(f"  {lo:4.2f}-{hi:4.2f}     {'/'.join(f'{x:.3f}' for x in e):>26}   "
                     f"{'/'.join(f'{x:.3f}' for x in m):>26}")
    i = rep["identified"]
    lines.append("  identified from the truth: a " + "/".join(f"{x:.3f}" for x in i["A22"]) + " 1/s, b "
                 + "/".join(f"{x:.3f}" for x in i["B"]) + ", residual " + "/".join(f"{x:.1%}" for x in i["fits"])
                 + f" (an unknown input per {i['block_s']:g}-s block)")
    if "learner" in rep:
        lr = rep["learner"]
        lines.append(f"  the learner's P (iteration {lr['iteration']}) is {lr['P_vs_truth_identified']:.1%} from that "
                     "model's GARE (per axis " + "/".join(f"{x:.1%}" for x in lr["P_per_axis"]) + ")")
    else:
        lines.append("  the learner never iterated: no P to judge")
    return lines
