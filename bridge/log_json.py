"""The JSON of a flight log's per-tick records in one formatting step each: the period's MAVLink frames
(``/mavlink/<dir>/<MESSAGE>``), the controller tick and Foxglove's frames for it (``/controller/tick``,
``/tf``, ``/pose/vehicle``, ``/pose/reference``).

Each template is made once from the record's fields; a finite float goes in as ``repr``, as the
``json`` module writes it. Where a value is not finite the caller takes the general path
(:mod:`bridge.mcap_log`), which writes ``null`` or ``NaN`` as it always has; tests/bridge/test_log_json.py
holds every record byte for byte equal to that path. No sockets here.
"""

from __future__ import annotations

import json
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass

from bridge import hot_frames
from controller import frames


def _finite(values) -> bool:  # noqa: ANN001 - a tuple or list of ints and floats
    """True unless a value is NaN or ±inf (their sum is then NaN or ±inf; an overflowing sum says False,
    which only sends the record the general way)."""
    s = sum(values)
    return s - s == 0


def _floats(n: int) -> str:
    return "[" + ",".join(["%r"] * n) + "]"


@dataclass(frozen=True)
class _FramePlan:
    name: str  # MAVLink message name
    body: object  # the payload's struct.Struct
    template: str  # the record with %r for each value, %d for the header's system and component
    values: Callable  # unpacked payload (wire order) -> the template's values (field order)


def _frame_plan(cls: type) -> _FramePlan:
    p = hot_frames.PLANS[cls.id]
    order, parts = [], []
    for name, (start, n) in zip(cls.fieldnames, p.fields):  # the fields in pymavlink's get_fieldnames() order
        order.extend(range(start, start + n) if n else (start,))
        parts.append(f"{json.dumps(name)}:" + (_floats(n) if n else "%r"))
    template = "{" + ",".join(parts) + ',"_sys":%d,"_comp":%d}'
    return _FramePlan(cls.msgname, p.body, template, operator.itemgetter(*order))


_FRAMES = {cls.id: _frame_plan(cls) for cls in hot_frames.HOT}


def frame(raw: bytes) -> tuple[str, bytes] | None:
    """(message name, JSON) of one whole unsigned MAVLink 2 frame of a period's message, its fields in
    pymavlink's order then ``_sys`` and ``_comp``; None for other frames and for non-finite values."""
    if raw[0] != 0xFD or raw[2] != 0:
        return None
    p = _FRAMES.get(raw[7] | raw[8] << 8 | raw[9] << 16)
    if p is None:
        return None
    size = p.body.size
    payload = raw[10 : 10 + raw[1]]
    if len(payload) < size:
        payload = payload + bytes(size - len(payload))  # MAVLink 2 trims the payload's trailing zeros
    t = p.body.unpack(payload)
    if not _finite(t):
        return None
    return p.name, (p.template % (*p.values(t), raw[5], raw[6])).encode()


_TICK = ('{"t":%r,"time_boot_ms":%d,"ref_pos":' + _floats(3) + ',"ref_vel":' + _floats(3) + ',"xi1":' + _floats(6)
         + ',"xi2":' + _floats(6) + ',"u1":' + _floats(3) + ',"u2":' + _floats(3) + ',"thrust":%r,"attitude_ref":'
         + _floats(3) + ',"learned":[%s,%s],"position":' + _floats(3) + ',"euler":%s}')
_STAMP = '{"timestamp":{"sec":%d,"nsec":%d},'
_XYZ = '{"x":%r,"y":%r,"z":%r}'
_XYZW = '{"x":%r,"y":%r,"z":%r,"w":%r}'
_TF = _STAMP + '"parent_frame_id":"world","child_frame_id":"base_link","translation":' + _XYZ + ',"rotation":' + _XYZW + "}"
_POSE = _STAMP + '"frame_id":"world","pose":{"position":' + _XYZ + ',"orientation":%s}}'
_WXYZ = '{"w":%r,"x":%r,"y":%r,"z":%r}'
_EULER = _floats(3)
TICK_VALUES = 42  # the packed tick (bridge.mcap_log.ProcessFlightLog.tick): its float64s, in order


def tick(v: list[float], now: int) -> tuple[bytes, bytes, bytes, bytes] | None:
    """The JSON of ``/controller/tick``, ``/tf``, ``/pose/vehicle`` and ``/pose/reference`` for one packed
    tick ``v`` (:data:`TICK_VALUES` floats) logged at ``now`` [ns]; None where a value other than the
    Euler angles is not finite (non-finite Euler angles are written as null, as the general path does)."""
    head = v[:39]
    if not _finite(head):
        return None
    e = v[39:42]
    euler = _EULER % tuple(e) if all(map(math.isfinite, e)) else "null"
    learned = "true" if v[30] else "false", "true" if v[31] else "false"
    rec = _TICK % (v[0], int(v[1]), *v[3:27], v[2], *v[27:30], *learned, *v[32:35], euler)
    sec, nsec = divmod(now, 1_000_000_000)
    px, py, pz = v[32:35]
    w, x, y, z = v[35:39]
    tf = _TF % (sec, nsec, px, py, pz, x, y, z, w)
    vehicle = _POSE % (sec, nsec, px, py, pz, _XYZW % (x, y, z, w))
    reference = _POSE % (sec, nsec, *v[3:6], _WXYZ % tuple(frames.euler_to_quaternion(v[27:30]).tolist()))
    return rec.encode(), tf.encode(), vehicle.encode(), reference.encode()


_V_ESTIMATE = '{"t0":%r,"t1":%r,"v1":' + _floats(3) + ',"v2":' + _floats(3) + "}"


def v_estimate(t0: float, t1: float, v1: list[float], v2: list[float]) -> bytes | None:
    """The JSON of one ``/controller/v_estimate`` record; None where a value is not finite."""
    values = (t0, t1, *v1, *v2)
    return (_V_ESTIMATE % values).encode() if _finite(values) else None
