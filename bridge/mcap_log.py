"""Flight logs in MCAP (SPEC §9): every MAVLink frame in and out, decoded messages, controller
internals, and Foxglove's 3-D frames, crash-safe (a chunk at least every second).

Channels (log time = wall clock, ns):

- ``/mavlink/raw/in``, ``/mavlink/raw/out`` — every frame received from the locked vehicle and sent
  to it, raw bytes, schemaless, message encoding ``mavlink`` (channel metadata: dialect, direction).
- ``/mavlink/in/<MESSAGE>``, ``/mavlink/out/<MESSAGE>`` — the same frames decoded, JSON with a
  ``jsonschema`` schema per message type.
- ``/controller/tick`` — t, reference, ξ₁, ξ₂, u₁, u₂, thrust, attitude reference, learned flags,
  measured position and attitude; ``/controller/v_estimate`` — each period's lumped disturbances
  v̄₁, v̄₂ from the telemetry increments (nominal model); ``/controller/cost`` (1 Hz, running J̄₁, J̄₂)
  and ``/controller/status`` (1 Hz: phase, learners, hold).
- ``/learner/<game>/iteration`` — weights and fit of every policy iteration, with the windows used.
- ``/tf`` (``foxglove.FrameTransform``: world ENU -> base_link FLU) and ``/pose/vehicle``,
  ``/pose/reference`` (``foxglove.PoseInFrame``) for Foxglove's 3-D panel.

A metadata record carries the dialect, versions and settings; an attachment carries the vehicle file.
"""

from __future__ import annotations

import fcntl
import json
import os
import pickle
import queue
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from mcap.writer import CompressionType, Writer

from bridge import hot_frames, log_json
from bridge.framing import loggable_frame
from bridge.mcap_messages import batch_appender
from controller import frames

_JSON_SCHEMA = "jsonschema"
_LENGTH = struct.Struct("<Q")  # the byte length of each pickled batch on the writer's pipe
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)
_HEAD3, _HEAD2 = struct.Struct("<3d"), struct.Struct("<2d")  # a packed tick's scalars (ProcessFlightLog.tick)
_NAN3 = np.full(3, np.nan)

_FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
        "translation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
        "rotation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}},
    },
}
_POSE_IN_FRAME = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {
        "timestamp": _FRAME_TRANSFORM["properties"]["timestamp"], "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}}},
    },
}
_TICK = {
    "title": "uav.controller.Tick", "type": "object",
    "properties": {k: {"type": "array", "items": {"type": "number"}} for k in
                   ("ref_pos", "ref_vel", "xi1", "xi2", "u1", "u2", "attitude_ref", "position", "euler")}
    | {"t": {"type": "number"}, "thrust": {"type": "number"}, "learned": {"type": "array"},
       "time_boot_ms": {"type": "integer"}},
}
_ITERATION = {
    "title": "uav.learner.Iteration", "type": "object",
    "properties": {"game": {"type": "string"}, "iteration": {"type": "integer"}, "windows": {"type": "integer"},
                   "P": {"type": "array"}, "K": {"type": "array"}, "L": {"type": "array"}, "Wc": {"type": "array"},
                   "step": {"type": "number"}, "residual": {"type": "number"}},
}


_INPUT = {"title": "uav.learner.Input", "type": "object",
          "properties": {k: {"type": "array"} for k in ("y", "yd", "u", "ref", "ref_nodes", "wrap")}
          | {"t": {"type": "number"}, "work": {"type": "boolean"}}}


def _list(a) -> list:  # noqa: ANN001
    return np.asarray(a, dtype=float).tolist()


def _jsonable(v):  # noqa: ANN001, ANN202
    if type(v) is int:
        return v
    if type(v) is float:
        return v if v == v and v not in (float("inf"), float("-inf")) else None
    if isinstance(v, (bytes, bytearray)):
        return v.decode("ascii", "replace").rstrip("\x00")
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


_ENCODE = json.JSONEncoder(separators=(",", ":"), check_circular=False).encode  # one encoder, not one per record


def _restart(t: float, why: str, terms: str | None) -> dict:
    """A learner restart's record: t [s], why, and the known terms its data carry from then on if that changed."""
    return {"t": t, "why": why} if terms is None else {"t": t, "why": why, "terms": terms}


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


class FlightLog:
    """An MCAP file being written; call :meth:`close` (also on errors) to write its summary.

    With ``threaded`` (the default) the records are serialised and written by a background thread:
    the control tick only queues them (about a µs each) and never waits for JSON or the disk.
    """

    def __init__(self, path: str | Path, metadata: dict[str, str], attachments: dict[str, bytes] | None = None,
                 flush_every: float = 1.0, threaded: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._fh, chunk_size=1 << 20, compression=CompressionType.ZSTD, enable_crcs=True,
                         enable_data_crcs=True)
        self._w.start(profile="", library="uav-games")
        self._add_many = batch_appender(self._w)  # add_message's records, a batch at a time
        self._pending: list[tuple] = []  # records not yet handed to the MCAP writer (see _commit)
        self._parser = None  # pymavlink's, for the frames log_json does not format
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.counts: dict[str, int] = {"raw_in": 0, "raw_out": 0}
        self._flush_every = flush_every
        self._last_flush = time.monotonic()
        self._w.add_metadata("flight", {k: str(v) for k, v in metadata.items()})
        for name, data in (attachments or {}).items():
            now = time.time_ns()
            self._w.add_attachment(log_time=now, create_time=now, name=name, media_type="text/plain", data=data)
        self._raw = {d: self._channel(f"/mavlink/raw/{d}", None, "mavlink",
                                      {"dialect": metadata.get("dialect", "common"), "direction": d})
                     for d in ("in", "out")}
        self.closed = False
        self._queue: queue.SimpleQueue | None = None
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        if threaded:
            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._thread.start()

    def _drain(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            if item is None:
                return
            fn, args = item
            try:
                fn(*args)
                if self._queue.empty():
                    self._commit()
            except BaseException as exc:  # noqa: BLE001 - keep the first error; the flight goes on
                self.error = self.error or exc

    def _submit(self, fn, *args) -> None:  # noqa: ANN001
        if self._queue is not None:
            self._queue.put((fn, args))
        else:
            fn(*args)

    # ------------------------------------------------------------------ channels
    def _schema(self, name: str, schema: dict) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._w.register_schema(name=name, encoding=_JSON_SCHEMA, data=json.dumps(schema).encode())
            self._schemas[name] = sid
        return sid

    def _channel(self, topic: str, schema: tuple[str, dict] | None, encoding: str = "json",
                 metadata: dict[str, str] | None = None) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schema(*schema) if schema is not None else 0
            cid = self._w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid,
                                           metadata=metadata or {})
            self._channels[topic] = cid
        return cid

    def _write(self, cid: int, data: bytes, t_ns: int | None = None) -> None:
        now = time.time_ns() if t_ns is None else t_ns
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._pending.append((cid, now, data, now, seq))
        if len(self._pending) >= 256:
            self._commit()

    def _commit(self) -> None:
        """The records written so far into the MCAP writer (in order), and a closed chunk at least every
        ``flush_every`` seconds. The writer process commits after each batch from the companion."""
        if self._pending:
            pending, self._pending = self._pending, []
            self._add_many(pending)
        if time.monotonic() - self._last_flush >= self._flush_every:
            self._w.flush()  # a closed chunk at least every second: a killed process loses ≤ 1 s
            self._last_flush = time.monotonic()

    def _json(self, topic: str, schema: tuple[str, dict], obj: dict, t_ns: int | None = None) -> None:
        self._write(self._channel(topic, schema), _ENCODE(obj).encode(), t_ns)

    # ------------------------------------------------------------------ records
    def frame(self, direction: str, msg, raw: bytes, t_ns: int | None = None) -> None:  # noqa: ANN001
        """One MAVLink frame ('in' or 'out'): raw and decoded (``t_ns``: log time, default now).
        Signatures are stripped and SETUP_SIGNING is never written (:func:`bridge.framing.loggable_frame`)."""
        raw = loggable_frame(raw)
        if not self.closed and raw is not None:
            self._submit(self._frame, direction, msg, raw, time.time_ns() if t_ns is None else t_ns)

    def frames(self, tapped: list[tuple]) -> None:
        """:meth:`frame` of each ``(direction, msg, raw, t_ns)`` (a link's tap hands them over so)."""
        for direction, msg, raw, t_ns in tapped:
            self.frame(direction, msg, raw, t_ns)

    def _frame(self, direction: str, msg, raw: bytes, now: int) -> None:  # noqa: ANN001
        """``msg``: the frame decoded, or None to decode it here (a period's frames need not be)."""
        fast = log_json.frame(raw)
        if fast is not None:
            cid = self._channels.get(f"/mavlink/{direction}/{fast[0]}")
            if cid is not None:  # (a new channel takes the general path below: it makes the schema)
                self._write(self._raw[direction], bytes(raw), now)
                self.counts[f"raw_{direction}"] += 1
                self._write(cid, fast[1], now)
                return
        if msg is None:
            if self._parser is None:
                from pymavlink.dialects.v20 import common as m2

                self._parser = m2.MAVLink(None)
                self._parser.robust_parsing = True
            try:
                msg = hot_frames.decode(self._parser, raw) or self._parser.decode(bytearray(raw))
            except Exception:  # noqa: BLE001 - the link checked it; a frame that does not decode is skipped
                return
        self._write(self._raw[direction], bytes(raw), now)
        self.counts[f"raw_{direction}"] += 1
        kind = msg.get_type()
        d = {k: _jsonable(getattr(msg, k)) for k in msg.get_fieldnames()}
        d["_sys"], d["_comp"] = msg.get_srcSystem(), msg.get_srcComponent()
        topic = f"/mavlink/{direction}/{kind}"
        cid = self._channels.get(topic)
        if cid is None:
            schema = {"title": f"mavlink.{kind}", "type": "object", "properties": {k: {} for k in d}}
            cid = self._channel(topic, (f"mavlink.{kind}", schema))
        self._write(cid, _ENCODE(d).encode(), now)

    def tick(self, out, time_boot_ms: int, position: np.ndarray, quaternion_enu: np.ndarray,  # noqa: ANN001
             euler: np.ndarray | None = None) -> None:
        """Controller internals of one tick, and the frames for Foxglove's 3-D panel."""
        if not self.closed:
            self._submit(self._tick, out, time_boot_ms, position, quaternion_enu, euler, time.time_ns())

    def _tick(self, out, time_boot_ms, position, quaternion_enu, euler, now) -> None:  # noqa: ANN001
        r = out.reference
        self._json("/controller/tick", ("uav.controller.Tick", _TICK), {
            "t": out.t, "time_boot_ms": int(time_boot_ms), "ref_pos": r.pos.tolist(), "ref_vel": r.vel.tolist(),
            "xi1": out.xi1.tolist(), "xi2": out.xi2.tolist(), "u1": out.u1.tolist(), "u2": out.u2.tolist(),
            "thrust": out.thrust, "attitude_ref": out.attitude_ref.tolist(), "learned": list(out.learned),
            "position": _list(position),
            "euler": _list(euler) if euler is not None and np.all(np.isfinite(euler)) else None}, now)
        w, x, y, z = (float(v) for v in quaternion_enu)
        ts = _stamp(now)
        self._json("/tf", ("foxglove.FrameTransform", _FRAME_TRANSFORM), {
            "timestamp": ts, "parent_frame_id": "world", "child_frame_id": "base_link",
            "translation": dict(zip("xyz", map(float, position))), "rotation": {"x": x, "y": y, "z": z, "w": w}}, now)
        self._json("/pose/vehicle", ("foxglove.PoseInFrame", _POSE_IN_FRAME), {
            "timestamp": ts, "frame_id": "world", "pose": {"position": dict(zip("xyz", map(float, position))),
                                                          "orientation": {"x": x, "y": y, "z": z, "w": w}}}, now)
        qr = frames.euler_to_quaternion(out.attitude_ref)
        self._json("/pose/reference", ("foxglove.PoseInFrame", _POSE_IN_FRAME), {
            "timestamp": ts, "frame_id": "world", "pose": {"position": dict(zip("xyz", map(float, r.pos))),
                                                          "orientation": dict(zip("wxyz", map(float, qr)))}}, now)

    def _tick_packed(self, v: list[float], now: int) -> None:
        """A tick packed as :meth:`ProcessFlightLog.tick` packs it (:data:`bridge.log_json.TICK_VALUES` floats)."""
        fast = log_json.tick(v, now)
        if fast is None:
            a = np.array(v)
            ref = SimpleNamespace(pos=a[3:6], vel=a[6:9])
            out = SimpleNamespace(t=v[0], thrust=v[2], reference=ref, xi1=a[9:15], xi2=a[15:21], u1=a[21:24],
                                  u2=a[24:27], attitude_ref=a[27:30], learned=(bool(v[30]), bool(v[31])))
            self._tick(out, int(v[1]), a[32:35], a[35:39], a[39:42], now)
            return
        for (topic, schema), data in zip(_TICK_CHANNELS, fast):
            self._write(self._channel(topic, schema), data, now)

    def iteration(self, game: str, it, bases) -> None:  # noqa: ANN001
        if not self.closed:
            self._submit(self._iteration, game, it, bases)

    def _iteration(self, game: str, it, bases) -> None:  # noqa: ANN001
        d = it.as_dict(bases)
        d["game"] = game
        self._json(f"/learner/{game}/iteration", ("uav.learner.Iteration", _ITERATION), d)

    def learner_input(self, game: str, args: tuple, worked: bool) -> None:
        """What one learner ingested this tick (exactly: JSON floats round-trip), for ``uav-replay relearn``."""
        if not self.closed:
            self._submit(self._learner_input, game, args, worked, time.time_ns())

    def _learner_input(self, game: str, args: tuple, worked: bool, now: int) -> None:
        t, y, yd, u, ref, ref_nodes, wrap = args
        self._json(f"/learner/{game}/input", ("uav.learner.Input", _INPUT), {
            "t": t, "y": _list(y), "yd": _list(yd), "u": [] if u is None else _list(u), "ref": _list(ref),
            "ref_nodes": _list(ref_nodes), "wrap": list(wrap), "work": worked}, now)

    def learner_restart(self, game: str, t: float, why: str, terms: str | None = None) -> None:
        """A learner started its data afresh before this tick's input (``uav-replay relearn`` does the same);
        ``terms``: the known signals its data carry from now on, where that changed."""
        self.record(f"/learner/{game}/restart", "uav.learner.Restart", _restart(t, why, terms))

    def record(self, topic: str, schema_title: str, fields: dict[str, np.ndarray | float], t_ns: int | None = None) -> None:
        """Any JSON record (e.g. the SITL's ground truth); arrays are converted in the writer thread."""
        if not self.closed:
            self._submit(self._record, topic, schema_title, fields, time.time_ns() if t_ns is None else t_ns)

    def _record(self, topic: str, title: str, fields: dict, now: int) -> None:
        obj = {k: (_list(v) if isinstance(v, np.ndarray) else v) for k, v in fields.items()}
        self._json(topic, (title, {"title": title, "type": "object", "properties": {k: {} for k in obj}}), obj, now)

    def close(self, summary: dict | None = None) -> None:
        if self.closed:
            return
        self.closed = True
        if self._queue is not None and self._thread is not None:
            self._queue.put(None)
            self._thread.join()
        self._commit()
        if summary is not None:
            flat = {k: json.dumps(v) if not isinstance(v, str) else v for k, v in summary.items()
                    if k not in ("position", "attitude")}
            self._w.add_metadata("summary", flat)
        self._w.finish()
        self._fh.close()


_V_ESTIMATE = ("uav.controller.VEstimate", {"title": "uav.controller.VEstimate", "type": "object",
                                            "properties": {k: {} for k in ("t0", "t1", "v1", "v2")}})
_TICK_CHANNELS = (("/controller/tick", ("uav.controller.Tick", _TICK)),
                  ("/tf", ("foxglove.FrameTransform", _FRAME_TRANSFORM)),
                  ("/pose/vehicle", ("foxglove.PoseInFrame", _POSE_IN_FRAME)),
                  ("/pose/reference", ("foxglove.PoseInFrame", _POSE_IN_FRAME)))


def _read_batches(rfd: int) -> Iterator:
    """The pickled batches of the companion's pipe, in order, until it closes it (or dies)."""
    with os.fdopen(rfd, "rb", buffering=1 << 20) as fh:
        while True:
            head = fh.read(_LENGTH.size)
            if len(head) < _LENGTH.size:
                return
            (n,) = _LENGTH.unpack(head)
            data = fh.read(n)
            if len(data) < n:
                return  # the companion died in the middle of a batch: what came before is in the file
            yield pickle.loads(data)


def _writer_main(path: str, metadata: dict, attachments: dict | None, flush_every: float, rfd: int,
                 wfd: int) -> None:
    """The writer process: decodes, serialises and writes what the companion sends through the pipe."""
    import signal as _signal

    os.close(wfd)  # the companion's end: the pipe ends (EOF) when the companion closes it or dies

    _signal.signal(_signal.SIGINT, _signal.SIG_IGN)  # Ctrl-C is the companion's to handle; it closes us
    try:
        os.nice(10)  # the control loop and the vehicle come first; the log catches up on spare CPU
    except OSError:
        pass
    log = FlightLog(path, metadata, attachments, flush_every, threaded=False)
    summary = None
    estimates = None
    if attachments and "vehicle.toml" in attachments:  # the nominal model, for the v estimate
        import tomllib

        from controller.games import NominalModel, attitude_game, position_game
        from controller.learning.irl import IntervalDisturbance
        from sitl_sim.vehicle import vehicle_from_dict

        model = NominalModel.from_vehicle(vehicle_from_dict(tomllib.loads(attachments["vehicle.toml"].decode())))
        estimates = (IntervalDisturbance(position_game(model)), IntervalDisturbance(attitude_game(model)))
    prev = None
    try:
        for batch in _read_batches(rfd):
            if isinstance(batch, tuple) and batch[0] == "close":  # ("close", summary or None)
                summary = batch[1]
                break
            for item in batch:
                prev = _write_item(log, estimates, prev, item)
            log._commit()
    finally:
        log.close(summary)


def _write_item(log: FlightLog, estimates, prev, item: tuple):  # noqa: ANN001, ANN201
    """One queued record into the log; returns the state the v estimate carries to the next tick
    (``estimates``: the two games' :class:`controller.learning.irl.IntervalDisturbance`, or None for none)."""
    kind = item[0]
    if kind == "frame":
        _, direction, raw, t_ns = item
        log._frame(direction, None, raw, t_ns)  # one whole frame, as the link's tap handed it over
    elif kind == "tick":
        a = np.frombuffer(item[1], dtype=np.float64)
        v = a.tolist()
        log._tick_packed(v, item[2])
        if estimates is not None and prev is not None and v[0] > prev[0]:
            xi1, xi2 = a[9:15], a[15:21]
            e1 = estimates[0](prev[0], v[0], prev[1], xi1, prev[3]).tolist()
            e2 = estimates[1](prev[0], v[0], prev[2], xi2, prev[4]).tolist()
            data = log_json.v_estimate(prev[0], v[0], e1, e2)
            if data is not None:
                log._write(log._channel("/controller/v_estimate", _V_ESTIMATE), data, item[2])
            else:  # (a value not finite: json's own encoding)
                log._json("/controller/v_estimate", _V_ESTIMATE, {"t0": prev[0], "t1": v[0], "v1": e1, "v2": e2},
                          item[2])
        return (v[0], a[9:15], a[15:21], a[21:24], a[24:27])
    elif kind == "status":
        log._record("/controller/status", "uav.controller.Status", item[1], item[2])
    elif kind == "cost":
        log._record("/controller/cost", "uav.controller.Cost", item[1], item[2])
    elif kind == "record":  # (kind, topic, schema title, fields, t_ns)
        log._record(*item[1:])
    elif kind == "input_packed":
        v = np.frombuffer(item[2], dtype=np.float64)
        wrap = tuple(int(i) for i in np.flatnonzero(v[43:46]))
        args = (float(v[0]), v[1:4], v[4:7], v[7:10], v[10:16].reshape(2, 3), v[16:43].reshape(3, 3, 3), wrap)
        log._learner_input(item[1], args, bool(v[46]), item[3])
    elif kind == "input_nodes_packed":
        v = np.frombuffer(item[2], dtype=np.float64)
        wrap = tuple(int(i) for i in np.flatnonzero(v[50:53]))
        u = v[8:17].reshape(3, 3) if v[7] else None
        args = (float(v[0]), v[1:4], v[4:7], u, v[17:23].reshape(2, 3), v[23:50].reshape(3, 3, 3), wrap)
        log._learner_input(item[1], args, bool(v[53]), item[3])
    elif kind == "iteration":
        log._iteration(*item[1:])
    return prev


class ProcessFlightLog:
    """:class:`FlightLog` written by a separate process: the control loop only collects bytes and small
    tuples (a few µs) and hands them over once per tick (one pickle written to a pipe, never waiting);
    the JSON, the MCAP bookkeeping and the disk never take its interpreter, and the writer runs at a
    lower priority. If the companion is killed, the writer finishes the file with everything the pipe
    holds."""

    def __init__(self, path: str | Path, metadata: dict[str, str], attachments: dict[str, bytes] | None = None,
                 flush_every: float = 1.0) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "ab"):
            pass  # fail here, in the companion, if the file cannot be written
        rfd, wfd = os.pipe()
        try:  # room for about a second of a fast flight's records, where the system allows it
            fcntl.fcntl(wfd, _F_SETPIPE_SZ, self.PIPE_BYTES)
        except OSError:
            pass
        self._proc = ctx.Process(target=_writer_main, args=(str(path), metadata, attachments, flush_every, rfd, wfd),
                                 name="uav-ctl-mcap", daemon=False)
        self._proc.start()
        os.close(rfd)
        os.set_blocking(wfd, False)
        self._fd: int | None = wfd
        self._backlog = bytearray()  # whole pickled batches the pipe could not take yet (their bytes in order)
        self.closed = False
        self.dropped = 0
        self._batch: list[tuple] = []

    def _put(self, item: tuple) -> None:
        if self.closed:
            return
        self._batch.append(item)
        if len(self._batch) >= self.BATCH:
            self._flush()

    BATCH = 64  # records per pipe message at most; a tick always ends one
    PIPE_BYTES = 1 << 20  # the pipe's capacity asked for (Linux allows up to /proc/sys/fs/pipe-max-size)
    BACKLOG_BYTES = 16 << 20  # beyond this much waiting for the writer, new records are dropped (counted)

    def _flush(self) -> None:
        """Hand the records so far to the writer: one pickle, written to the pipe without ever blocking
        (what the pipe cannot take now waits here and goes first next time), in the control loop's own
        thread: no feeder thread takes the interpreter while the next telemetry is waited for."""
        if not self._batch:
            return
        batch, self._batch = self._batch, []
        if self._fd is None or len(self._backlog) > self.BACKLOG_BYTES:
            self.dropped += len(batch)  # the writer is gone or far behind: the tick never waits for it
            return
        self._append(batch)
        self._write_backlog()

    def _append(self, obj: object) -> None:
        """``obj`` pickled, after its byte length, at the end of what waits for the pipe."""
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        self._backlog += _LENGTH.pack(len(data))
        self._backlog += data

    def _write_backlog(self) -> None:
        while self._backlog and self._fd is not None:
            try:
                n = os.write(self._fd, self._backlog)
            except BlockingIOError:
                return  # the pipe is full: the writer is behind; the rest goes next time
            except OSError:  # the writer died: nothing more can reach the file
                self._backlog.clear()
                os.close(self._fd)
                self._fd = None
                return
            del self._backlog[:n]

    def frame(self, direction: str, msg, raw: bytes, t_ns: int | None = None) -> None:  # noqa: ANN001
        self.frames([(direction, msg, raw, time.time_ns() if t_ns is None else t_ns)])

    def frames(self, tapped: list[tuple]) -> None:
        """:meth:`frame` of each ``(direction, msg, raw, t_ns)`` (a link's tap hands them over so)."""
        if self.closed:
            return
        batch = self._batch
        for direction, _, raw, t_ns in tapped:
            raw = loggable_frame(raw)  # no key material or signatures cross into the writer process
            if raw is not None:
                batch.append(("frame", direction, raw, t_ns))
        if len(batch) >= self.BATCH:
            self._flush()

    def tick(self, out, time_boot_ms: int, position, quaternion_enu, euler=None) -> None:  # noqa: ANN001
        r = out.reference
        # log_json.TICK_VALUES float64s, as np.concatenate of these would lay them out (each part's bytes joined)
        parts = [_HEAD3.pack(out.t, time_boot_ms, out.thrust)]
        for a in (r.pos, r.vel, out.xi1, out.xi2, out.u1, out.u2, out.attitude_ref):
            parts.append(np.asarray(a, dtype=np.float64).tobytes())
        parts.append(_HEAD2.pack(float(out.learned[0]), float(out.learned[1])))
        for a in (position, quaternion_enu, euler if euler is not None else _NAN3):
            parts.append(np.asarray(a, dtype=np.float64).tobytes())
        self._put(("tick", b"".join(parts), time.time_ns()))
        self._flush()

    def iteration(self, game: str, it, bases) -> None:  # noqa: ANN001
        self._put(("iteration", game, it, bases))

    def status(self, fields: dict) -> None:
        self._put(("status", fields, time.time_ns()))

    def cost(self, fields: dict) -> None:
        self._put(("cost", fields, time.time_ns()))

    def learner_restart(self, game: str, t: float, why: str, terms: str | None = None) -> None:
        self._put(("record", f"/learner/{game}/restart", "uav.learner.Restart", _restart(t, why, terms), time.time_ns()))

    def learner_input(self, game: str, args: tuple, worked: bool) -> None:
        t, y, yd, u, ref, ref_nodes, wrap = args
        flags = np.zeros(3)
        flags[list(wrap)] = 1.0
        if u is None or np.ndim(u) == 2:  # the model-free learner's: the last tick's input at its nodes (or none yet)
            uu = np.zeros(9) if u is None else np.ravel(u)
            packed = np.concatenate([[t], y, yd, [0.0 if u is None else 1.0], uu, np.ravel(ref), np.ravel(ref_nodes),
                                     flags, [float(worked)]])
            self._put(("input_nodes_packed", game, packed.tobytes(), time.time_ns()))
            return
        packed = np.concatenate([[t], y, yd, u, np.ravel(ref), np.ravel(ref_nodes), flags, [float(worked)]])
        self._put(("input_packed", game, packed.tobytes(), time.time_ns()))

    def close(self, summary: dict | None = None) -> None:
        if self.closed:
            return
        self._flush()
        self.closed = True
        if self._fd is not None:
            self._append(("close", summary))
            os.set_blocking(self._fd, True)  # at the end the rest may take its time
            self._write_backlog()
            os.close(self._fd)
            self._fd = None
        self._proc.join(timeout=60)


# ---------------------------------------------------------------------- reading
MCAP_MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "uav-games"  # the header's library of every log this project writes (uav-ctl, uav-sitl, uav-replay)


class LogReadError(ValueError):
    """A log that cannot be read; the message says which file, what is wrong and what to do."""


def _looks_like(head: bytes) -> str:
    """What a file that is not MCAP seems to be, from its first bytes."""
    for magic, kind in ((b"\x89PNG", "a PNG image"), (b"\x1f\x8b", "gzip data"), (b"PK\x03\x04", "a zip archive"),
                        (b"%PDF", "a PDF document"), (b"#ROSBAG", "a ROS 1 bag")):
        if head.startswith(magic):
            return f"it is {kind}"
    if head and all(32 <= b < 127 or b in b"\t\r\n" for b in head):
        return "it is text"
    return f"it starts with bytes {head.hex(' ')}"


def check_log_file(path: str | Path, complete: bool = True) -> None:
    """Raise :class:`LogReadError` unless ``path`` is an MCAP file (and, if ``complete``, one that
    was finished: a killed writer leaves no footer)."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
            size = fh.seek(0, 2)
            fh.seek(max(0, size - len(MCAP_MAGIC)))
            tail = fh.read()
    except OSError as exc:
        raise LogReadError(f"cannot read log {p}: {exc.strerror}") from None
    if size == 0:
        raise LogReadError(f"log {p} is empty (0 bytes): nothing was written to it")
    if head != MCAP_MAGIC:
        raise LogReadError(f"{p} is not an MCAP file ({_looks_like(head)}); give a log written with --log")
    if complete and (size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC):
        raise LogReadError(f"log {p} is cut short ({size} bytes, no MCAP footer: was its writer killed?); "
                           f"recover what it holds with: uav-replay --recover {p} OUT.mcap")


def _read_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged MCAP file raises (the mcap package's own errors, decompression, decoding)."""
    import struct
    import zlib

    from mcap.exceptions import McapError
    from mcap.stream_reader import CRCValidationError

    errors: tuple[type[BaseException], ...] = (McapError, CRCValidationError, struct.error, zlib.error, EOFError,
                                               UnicodeDecodeError, json.JSONDecodeError, KeyError, IndexError)
    try:
        import zstandard

        errors += (zstandard.ZstdError,)
    except ImportError:  # pragma: no cover - a dependency of mcap's zstd chunks
        pass
    return errors


@contextmanager
def read_log(path: str | Path, ours: bool = True) -> Iterator:
    """An ``mcap`` reader of the finished log ``path`` (``ours``: one written by this project),
    with CRCs checked; every problem, found on opening or while reading in the ``with`` block,
    is a :class:`LogReadError` that names the file and says what to do."""
    from mcap.reader import make_reader

    check_log_file(path)
    errors = _read_errors()
    with open(path, "rb") as fh:
        try:
            reader = make_reader(fh, validate_crcs=True)
            library = reader.get_header().library
            if ours and not library.startswith(LIBRARY):
                summary = reader.get_summary()
                topics = sorted({c.topic for c in summary.channels.values()}) if summary is not None else []
                shown = ", ".join(topics[:5]) + (", ..." if len(topics) > 5 else "")
                raise LogReadError(f"{path} is an MCAP file from {library or 'an unknown writer'!r} "
                                   f"(channels: {shown or 'none'}), not a log of uav-ctl or uav-sitl")
            yield reader
        except errors as exc:
            raise LogReadError(f"log {path} is damaged ({type(exc).__name__}: {exc}); recover what is readable "
                               f"with: uav-replay --recover {path} OUT.mcap") from None


def log_vehicle(reader, path: str | Path, required: bool = True):  # noqa: ANN001, ANN201 - an mcap reader; a Vehicle
    """The vehicle file the flight's controller believed (uav-ctl's ``vehicle.toml`` attachment), from a
    :func:`read_log` reader; None where there is none and it is not ``required``."""
    import tomllib

    from sitl_sim.vehicle import vehicle_from_dict

    for att in reader.iter_attachments():
        if att.name == "vehicle.toml":
            return vehicle_from_dict(tomllib.loads(att.data.decode()), source=f"{path}:vehicle.toml")
    if required:
        raise LogReadError(f"log {path} carries no vehicle file attachment; it was not written by uav-ctl --log")
    return None
