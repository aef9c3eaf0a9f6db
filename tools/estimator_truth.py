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
from dataclasses import dataclass

import numpy as np

from bridge.mcap_log import LogReadError, log_vehicle, read_log
from controller import frames

#: [Hz] the edges of the bands the errors are reported in (the figure eight lives below 0.3 Hz)
BANDS = (0.0, 0.05, 0.3, 1.2, 5.0)
#: [s] the identified model's unknown input: a constant and a trend of its own in blocks of this length
BLOCK = 2.0
#: samples per run of the identification (0.25 s at 100 Hz): the truth's velocity comes in whole cm/s, whose
#: steps over a 0.1-s run leave ~15 % of a perfect estimator's flight unexplained (5-8 % over 0.25 s)
CHUNK = 25
#: [m] the sphere the truth's latitude and longitude are turned into metres on
EARTH_RADIUS = 6_371_000.0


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


@dataclass(frozen=True)
class Truth:
    """The truth at given vehicle-clock instants: position [m, ENU, about its first sample], velocity
    [m/s, ENU] and the thrust axis (the body's up axis, a unit vector in ENU)."""

    position: np.ndarray
    velocity: np.ndarray
    axis: np.ndarray


def _truth_samples(series: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The truth's samples in time order: their instants on the vehicle's clock [s], position [m, ENU, about
    the first], velocity [m/s, ENU] and attitude quaternion (body FRD -> NED, w x y z, one hemisphere)."""
    hil, lpos = series["/mavlink/in/HIL_STATE_QUATERNION"], series["/mavlink/in/LOCAL_POSITION_NED"]
    stamped = np.array([d["time_usec"] for d in hil], dtype=float) * 1e-6
    if not np.all(stamped > 0):  # PX4: no stamp; by arrival, through LOCAL_POSITION_NED's arrivals and stamps
        arr = np.array([d["_arrival"] for d in lpos])
        boot = np.array([d["time_boot_ms"] for d in lpos]) * 1e-3
        order = np.argsort(arr, kind="stable")
        stamped = np.interp([d["_arrival"] for d in hil], arr[order], boot[order])
    order = np.argsort(stamped, kind="stable")
    hil = [hil[k] for k in order]
    v = frames.ned_to_enu(np.array([[d["vx"], d["vy"], d["vz"]] for d in hil], dtype=float) * 1e-2)
    lat, lon = (np.radians(np.array([d[k] for d in hil], dtype=float) * 1e-7) for k in ("lat", "lon"))
    up = np.array([d["alt"] for d in hil], dtype=float) * 1e-3  # [mm] -> [m]
    # flat earth about the first sample: a figure eight spans metres, where that is exact to well below a mm
    p = np.stack([(lon - lon[0]) * EARTH_RADIUS * np.cos(lat[0]), (lat - lat[0]) * EARTH_RADIUS, up - up[0]], axis=1)
    q = np.array([d["attitude_quaternion"] for d in hil], dtype=float)  # body FRD -> NED, w x y z
    flip = np.cumprod(np.where(np.einsum("ij,ij->i", q[1:], q[:-1]) < 0, -1.0, 1.0))  # one hemisphere throughout
    q[1:] *= flip[:, None]
    return stamped[order], p, v, q


def _up_axis(q_ned_frd: np.ndarray) -> np.ndarray:
    """The body's up axis in ENU (..., 3) of MAVLink attitude quaternions (..., 4)."""
    flat = q_ned_frd.reshape(-1, 4)
    up = np.array([frames.quaternion_to_rotation(frames.quat_ned_frd_to_enu_flu(x))[:, 2] for x in flat])
    return up.reshape(q_ned_frd.shape[:-1] + (3,))


def truth_at(samples: tuple, boot_s: np.ndarray) -> Truth:
    """The truth at vehicle-clock instants ``boot_s`` [s] from :func:`_truth_samples`' ``samples``, interpolated
    (the attitude by its normalised quaternion's components: samples 20 ms apart)."""
    t, p, v, q = samples
    on = lambda x: np.stack([np.interp(boot_s, t, x[:, k]) for k in range(x.shape[1])], axis=-1)  # noqa: E731
    return Truth(on(p), on(v), _up_axis(on(q)))


def band_rms(x: np.ndarray, fs: float, bands: tuple[float, ...] = BANDS) -> np.ndarray:
    """RMS of each column of the uniformly sampled ``x`` (N, d) in each band [lo, hi) Hz: (len(bands) - 1, d)."""
    from scipy.signal import welch

    f, S = welch(x - x.mean(axis=0), fs=fs, nperseg=min(len(x), 4096), axis=0)
    df = f[1] - f[0]
    return np.array([np.sqrt(S[(f >= lo) & (f < hi)].sum(axis=0) * df) for lo, hi in zip(bands, bands[1:])])


def _on_truths_axis(u: np.ndarray, axis: np.ndarray, gravity: float) -> np.ndarray:
    """The learner's input u = ‖a‖ R(ϑ) b_z − g b_z (..., G, 3) [m/s², ENU] turned onto the true thrust axis at
    each node (..., G, 3): the same commanded specific force ‖a‖ along the axis the vehicle really had."""
    g = np.array([0.0, 0.0, gravity])
    return np.linalg.norm(u + g, axis=-1, keepdims=True) * axis - g


def truth_report(path: str, after: float = 10.0, relearn_on_truth: bool = True) -> dict:
    """The velocity and the thrust axis the learner flew on against the truth, by band, beside the
    truth's own motion; the position game's model identified from the truth (ÿᵢ = aᵢẏᵢ + bᵢuᵢ + cᵢ(t),
    with the truth's velocity and the commanded specific force along the truth's thrust axis; c a
    constant and a trend in each block of :data:`BLOCK` s, over runs of :data:`CHUNK` samples from
    ``after`` s); the learner's last P against its GARE; and (``relearn_on_truth``) the position learner
    re-run on the very same flight with the truth's position and velocity in place of the estimator's,
    and with the truth's thrust axis in its input as well (``uav-replay relearn`` with those records):
    what the learner learns where the estimator's errors are gone."""
    from controller.games import Costs
    from controller.gare import relative_error, solve_gare
    from tools.ground_truth import axis_errors, identify_from_learner_inputs

    s = _series(path)
    ticks = s["/controller/tick"]
    tick_t = np.array([d["t"] for d in ticks])
    tick_boot = np.array([d["time_boot_ms"] for d in ticks]) * 1e-3
    recs = s["/learner/position/input"]
    t_all = np.array([d["t"] for d in recs])
    samples = _truth_samples(s)
    truth_all = truth_at(samples, np.interp(t_all, tick_t, tick_boot))  # at each sample, on the vehicle's clock
    has_u = np.array([bool(d["u"]) for d in recs])
    # the input's nodes lie inside the interval that ends at each sample: the truth's axis there
    from controller.learning.irl import GAUSS_NODES

    prev = np.concatenate([[t_all[0]], t_all[:-1]])
    node_t = prev[:, None] + GAUSS_NODES[None, :] * (t_all - prev)[:, None]
    node_axis = truth_at(samples, np.interp(node_t, tick_t, tick_boot)).axis  # (N, G, 3)
    gravity = _believed_gravity(path)
    rows = np.flatnonzero(has_u)
    t = t_all[rows]
    flown = np.array([recs[k]["yd"] for k in rows])
    truth = truth_all.velocity[rows]
    u = np.array([recs[k]["u"] for k in rows])
    u_truth = _on_truths_axis(u, node_axis[rows], gravity)
    flown_axis = (u + np.array([0.0, 0.0, gravity]))[:, 1]
    flown_axis /= np.linalg.norm(flown_axis, axis=1, keepdims=True)  # the middle node's
    late = t >= after
    grid = np.arange(t[late][0], t[late][-1], 0.01)  # a uniform 100 Hz grid for the bands
    on = lambda x: np.stack([np.interp(grid, t, x[:, k]) for k in range(x.shape[1])], axis=1)  # noqa: E731
    err, mot = band_rms(on(flown - truth), 100.0), band_rms(on(truth), 100.0)
    axis_err = band_rms(on((flown_axis - node_axis[rows, 1])[:, :2]), 100.0)
    axis_mot = band_rms(on(node_axis[rows, 1, :2]), 100.0)
    ident = identify_from_learner_inputs(t, truth, u_truth, costs=Costs.paper(), chunk=CHUNK, after=after, block=BLOCK)
    sol = solve_gare(ident.game)
    out = {"log": path, "samples": len(t), "from_s": float(t[late][0]),
           "bands_hz": [list(b) for b in zip(BANDS, BANDS[1:])],
           "velocity_error_rms": err.tolist(), "truth_velocity_rms": mot.tolist(),
           "thrust_axis_error_rms": axis_err.tolist(), "truth_thrust_axis_rms": axis_mot.tolist(),
           "identified": {"A22": np.diag(ident.game.F[3:, 3:]).tolist(), "B": np.diag(ident.game.G[3:]).tolist(),
                          "c": ident.c.tolist(), "fits": ident.fits.tolist(), "block_s": BLOCK,
                          "run_samples": CHUNK, "input": "commanded specific force along the truth's thrust axis"}}
    its = s["/learner/position/iteration"]
    if its:
        P = np.array(its[-1]["P"])
        out["learner"] = {"iteration": its[-1]["iteration"], "P_vs_truth_identified": relative_error(P, sol.P),
                          "P_per_axis": axis_errors(P, sol.P)}
    if relearn_on_truth:
        from tools.replay_cli import relearn

        offset = np.mean([np.array(recs[k]["y"]) - truth_all.position[k] for k in range(len(recs)) if t_all[k] >= after],
                         axis=0)  # the truth's origin is not the estimator's: put it where the flight was, on average
        state = [dict(d, y=(truth_all.position[k] + offset).tolist(), yd=truth_all.velocity[k].tolist())
                 for k, d in enumerate(recs)]
        both = [dict(d, u=_on_truths_axis(np.array(d["u"]), node_axis[k], gravity).tolist() if d["u"] else d["u"])
                for k, d in enumerate(state)]
        out["relearned_on_truth"] = {}
        for name, rows_ in (("position and velocity", state), ("position, velocity and thrust axis", both)):
            hist = relearn(path, replace={"position": rows_})["position"]
            rep = {"status": hist["status"], "iterations": len(hist["history"]), "ended_at_s": hist["ended_at_s"]}
            if hist["history"]:
                P = np.array(hist["history"][-1]["P"])
                rep.update(P_vs_truth_identified=relative_error(P, sol.P), P_per_axis=axis_errors(P, sol.P))
            out["relearned_on_truth"][name] = rep
    return out


def _believed_gravity(path: str) -> float:
    """g [m/s²] of the vehicle file the flight's controller believed: the learner's input is the commanded
    specific force minus it."""
    with read_log(path) as reader:
        return float(log_vehicle(reader, path).body.gravity)


def describe(rep: dict) -> list[str]:
    """The report as lines for the terminal."""
    lines = [f"{rep['log']}: {rep['samples']} position-learner samples judged against the vehicle's ground truth "
             f"(from {rep['from_s']:.1f} s)",
             "  band [Hz]      velocity flown on - truth, RMS [m/s] (x/y/z)   the truth's own motion [m/s]"]
    for (lo, hi), e, m in zip(rep["bands_hz"], rep["velocity_error_rms"], rep["truth_velocity_rms"]):
        lines.append(f"  {lo:4.2f}-{hi:4.2f}     {'/'.join(f'{x:.3f}' for x in e):>26}   "
                     f"{'/'.join(f'{x:.3f}' for x in m):>26}")
    lines.append("  thrust axis flown on - truth, RMS [rad] (x/y)          the truth's own tilt [rad]")
    for (lo, hi), e, m in zip(rep["bands_hz"], rep["thrust_axis_error_rms"], rep["truth_thrust_axis_rms"]):
        lines.append(f"  {lo:4.2f}-{hi:4.2f}     {'/'.join(f'{x:.4f}' for x in e):>26}   "
                     f"{'/'.join(f'{x:.4f}' for x in m):>26}")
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
    for name, r in rep.get("relearned_on_truth", {}).items():
        what = (f"{r['P_vs_truth_identified']:.1%} from that GARE (per axis "
                + "/".join(f"{x:.1%}" for x in r["P_per_axis"]) + ")") if "P_per_axis" in r else "no P"
        at = f" at {r['ended_at_s']:.1f} s" if r.get("ended_at_s") is not None else ""
        lines.append(f"  relearned on the truth's {name}: {r['status']}{at} after {r['iterations']} iterations, {what}")
    return lines
