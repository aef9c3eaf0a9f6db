"""Flight logs in MCAP (SPEC §9): every MAVLink frame in and out, decoded messages, controller
internals, and Foxglove's 3-D frames, crash-safe (a chunk at least every second).

Channels (log time = wall clock, ns):

- ``/mavlink/raw/in``, ``/mavlink/raw/out`` — every frame received from the locked vehicle and sent
  to it, raw bytes, schemaless, message encoding ``mavlink`` (channel metadata: dialect, direction).
- ``/mavlink/in/<MESSAGE>``, ``/mavlink/out/<MESSAGE>`` — the same frames decoded, JSON with a
  ``jsonschema`` schema per message type.
- ``/controller/tick`` — t, reference, ξ₁, ξ₂, u₁, u₂, thrust, attitude reference, learned flags.
- ``/learner/<game>/iteration`` — weights and fit of every policy iteration, with the windows used.
- ``/tf`` (``foxglove.FrameTransform``: world ENU -> base_link FLU) and ``/pose/vehicle``,
  ``/pose/reference`` (``foxglove.PoseInFrame``) for Foxglove's 3-D panel.

A metadata record carries the dialect, versions and settings; an attachment carries the vehicle file.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from controller import frames

_JSON_SCHEMA = "jsonschema"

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
    if isinstance(v, (bytes, bytearray)):
        return v.decode("ascii", "replace").rstrip("\x00")
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


class FlightLog:
    """An MCAP file being written; call :meth:`close` (also on errors) to write its summary."""

    def __init__(self, path: str | Path, metadata: dict[str, str], attachments: dict[str, bytes] | None = None,
                 flush_every: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._fh, chunk_size=1 << 20, compression=CompressionType.ZSTD, enable_crcs=True,
                         enable_data_crcs=True)
        self._w.start(profile="", library="uav-games")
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
        self._w.add_message(channel_id=cid, log_time=now, data=data, publish_time=now, sequence=seq)
        if time.monotonic() - self._last_flush >= self._flush_every:
            self._w.flush()  # a closed chunk at least every second: a killed process loses ≤ 1 s
            self._last_flush = time.monotonic()

    def _json(self, topic: str, schema: tuple[str, dict], obj: dict, t_ns: int | None = None) -> None:
        self._write(self._channel(topic, schema), json.dumps(obj, separators=(",", ":")).encode(), t_ns)

    # ------------------------------------------------------------------ records
    def frame(self, direction: str, msg, raw: bytes, t_ns: int | None = None) -> None:  # noqa: ANN001
        """One MAVLink frame ('in' or 'out'): raw and decoded (``t_ns``: log time, default now)."""
        if self.closed:
            return
        now = time.time_ns() if t_ns is None else t_ns
        self._write(self._raw[direction], bytes(raw), now)
        self.counts[f"raw_{direction}"] += 1
        kind = msg.get_type()
        d = {k: _jsonable(getattr(msg, k)) for k in msg.get_fieldnames()}
        d["_sys"], d["_comp"] = msg.get_srcSystem(), msg.get_srcComponent()
        schema = {"title": f"mavlink.{kind}", "type": "object",
                  "properties": {k: {} for k in d}}
        self._json(f"/mavlink/{direction}/{kind}", (f"mavlink.{kind}", schema), d, now)

    def tick(self, out, time_boot_ms: int, position: np.ndarray, quaternion_enu: np.ndarray,  # noqa: ANN001
             euler: np.ndarray | None = None) -> None:
        """Controller internals of one tick, and the frames for Foxglove's 3-D panel."""
        if self.closed:
            return
        now = time.time_ns()
        r = out.reference
        self._json("/controller/tick", ("uav.controller.Tick", _TICK), {
            "t": out.t, "time_boot_ms": int(time_boot_ms), "ref_pos": r.pos.tolist(), "ref_vel": r.vel.tolist(),
            "xi1": out.xi1.tolist(), "xi2": out.xi2.tolist(), "u1": out.u1.tolist(), "u2": out.u2.tolist(),
            "thrust": out.thrust, "attitude_ref": out.attitude_ref.tolist(), "learned": list(out.learned),
            "position": _list(position), "euler": _list(euler) if euler is not None else None}, now)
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

    def iteration(self, game: str, it, bases) -> None:  # noqa: ANN001
        if self.closed:
            return
        d = it.as_dict(bases)
        d["game"] = game
        self._json(f"/learner/{game}/iteration", ("uav.learner.Iteration", _ITERATION), d)

    def learner_input(self, game: str, args: tuple, worked: bool) -> None:
        """What one learner ingested this tick (exactly: JSON floats round-trip), for ``uav-replay relearn``."""
        if self.closed:
            return
        t, y, yd, u, ref, ref_nodes, wrap = args
        self._json(f"/learner/{game}/input", ("uav.learner.Input", _INPUT), {
            "t": t, "y": _list(y), "yd": _list(yd), "u": _list(u), "ref": _list(ref), "ref_nodes": _list(ref_nodes),
            "wrap": list(wrap), "work": worked})

    def close(self, summary: dict | None = None) -> None:
        if self.closed:
            return
        if summary is not None:
            flat = {k: json.dumps(v) if not isinstance(v, str) else v for k, v in summary.items()
                    if k not in ("position", "attitude")}
            self._w.add_metadata("summary", flat)
        self._w.finish()
        self._fh.close()
        self.closed = True
