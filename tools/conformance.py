"""What an autopilot answers to one scripted client sequence: the record that the real SITLs and our
personalities are compared on (the conformance half of the SITL-personality issue).

The sequence, for either firmware (its modes and parameter names differ, nothing else):

    heartbeat            the first HEARTBEAT: autopilot, type, modes, ids, seconds to it
    arm_before_ready     an arm command right after it: its ACK, the pre-arm bit and the STATUSTEXTs
                         around it (disarmed again if it armed)
    unasked_streams      what arrives in 4.5 s without asking (rates on the vehicle's clock)
    params               the parameters a companion relies on: value and type, or absent
    set_message_interval ATTITUDE and LOCAL_POSITION_NED asked at 100 Hz: ACKs, rates that arrive
    readiness            seconds until a local position and a healthy pre-arm bit (bounded)
    offboard_no_stream   offboard asked without setpoints: ACK, mode after
    offboard             offboard asked after 1.5 s of level setpoints: ACK, mode after
    arm                  arm: ACK, armed in the heartbeat
    climb_hold           2 s of climb thrust, 2 s of hover thrust: altitude change of each
    setpoint_loss        setpoints stopped: mode and armed changes over 15 s, with their times
    unsupported_command  a command nobody implements: its ACK
    land                 NAV_LAND: ACK, seconds to disarm (bounded), then a forced disarm

Beside the steps, a record keeps every STATUSTEXT and EVENT (PX4's events protocol: id, arguments, the
step it came in) and the altitude every 0.5 s after the setpoints stop; the diff compares the steps.
Times are wall seconds (the SITLs run in real time); rates are measured on the vehicle's clock.
I/O lives here (tools/); nothing of it is in controller/.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m2

from bridge.dialects import PX4, ArduPilot
from bridge import events as _events  # noqa: F401 - so PX4's EVENTs are decoded (pymavlink 2.4.50 has none)
from bridge.framing import param_from_wire

PX4_OFFBOARD, AP_GUIDED_NOGPS = 6, 20
PARAMS = {
    "px4": ("MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "NAV_DLL_ACT"),
    "ardupilot": ("MOT_THST_HOVER", "GUID_OPTIONS", "GUID_TIMEOUT", "MOT_THST_EXPO", "ATC_ANGLE_BOOST",
                  "FS_GCS_ENABLE", "WPNAV_SPEED_UP"),
}
UNSUPPORTED = 31010  # MAV_CMD_USER_1: reserved for users, implemented by neither autopilot


def result_name(result: int) -> str:
    e = m2.enums["MAV_RESULT"].get(result)
    return e.name.removeprefix("MAV_RESULT_") if e else str(result)


@dataclass
class Session:
    """One connection to the target and what it has said (all messages are counted as they pass)."""

    conn: object
    firmware: str = ""
    target: tuple[int, int] = (1, 1)
    hb: object = None
    statustext: list[tuple[float, str]] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)  # EVENT messages (PX4's events protocol), as received
    step: str = ""  # what the sequence is doing (said with each EVENT)
    stamps: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    last: dict[str, object] = field(default_factory=dict)
    t0: float = field(default_factory=time.monotonic)
    locked: bool = False  # once the target is known, only its messages count

    def now(self) -> float:
        return time.monotonic() - self.t0

    def pump(self, seconds: float, until=None, setpoint=None, rate: float = 50.0):  # noqa: ANN001, ANN201
        """Read for ``seconds`` (or until ``until(msg)`` is true: returns that message), sending our
        heartbeat at 1 Hz and ``setpoint()`` at ``rate`` Hz if given."""
        end = time.monotonic() + seconds
        next_hb = next_sp = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_hb:
                self.conn.mav.heartbeat_send(m2.MAV_TYPE_ONBOARD_CONTROLLER, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = now + 1.0
            if setpoint is not None and now >= next_sp:
                setpoint()
                next_sp = now + 1.0 / rate
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "BAD_DATA" or (self.locked and msg.get_srcSystem() != self.target[0]):
                continue
            self.last[kind] = msg
            stamp = getattr(msg, "time_boot_ms", None)
            if stamp is not None:
                self.stamps[kind].append(int(stamp))
            if kind == "STATUSTEXT":
                self.statustext.append((round(self.now(), 2), msg.text))
            elif kind == "EVENT":
                self.events.append({"t": round(self.now(), 2), "step": self.step, "id": msg.id,
                                    "sequence": msg.sequence, "log_levels": msg.log_levels,
                                    "arguments": bytes(msg.arguments).hex()})
            if kind == "HEARTBEAT" and msg.get_srcComponent() == self.target[1]:
                self.hb = msg
            if until is not None and until(msg):
                return msg
        return None

    def command(self, command: int, *params: float, timeout: float = 3.0, setpoint=None) -> str:  # noqa: ANN001
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(*self.target, command, 0, *p)
        ack = self.pump(timeout, lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, setpoint)
        return result_name(ack.result) if ack is not None else "no answer"

    def rates(self, seconds: float, setpoint=None) -> dict[str, float]:  # noqa: ANN001
        """Messages with a time_boot_ms, and how many new stamps per second of the vehicle's clock."""
        self.stamps.clear()
        self.pump(seconds, setpoint=setpoint)
        out = {}
        for kind, st in self.stamps.items():
            u = sorted(set(st))
            if len(u) >= 3 and u[-1] > u[0]:
                out[kind] = round((len(u) - 1) / ((u[-1] - u[0]) / 1000.0), 1)
        return dict(sorted(out.items()))

    def mode(self) -> dict:
        hb = self.hb
        if hb is None:
            return {}
        armed = bool(hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.firmware == "px4":
            return {"main_mode": (hb.custom_mode >> 16) & 0xFF, "sub_mode": hb.custom_mode >> 24, "armed": armed,
                    "system_status": hb.system_status}
        return {"custom_mode": hb.custom_mode, "armed": armed, "system_status": hb.system_status}

    def offboard(self) -> tuple[int, int, int]:
        main = PX4_OFFBOARD if self.firmware == "px4" else AP_GUIDED_NOGPS
        return (m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, 0)

    def setpoint(self, thrust: float):  # noqa: ANN201
        def send() -> None:
            stamp = int(self.now() * 1000) & 0xFFFFFFFF
            self.conn.mav.set_attitude_target_send(stamp, *self.target, 0b00000111, [1.0, 0.0, 0.0, 0.0],
                                                   0.0, 0.0, 0.0, thrust)
        return send


def _params(s: Session) -> dict:
    out = {}
    for name in PARAMS[s.firmware]:
        s.conn.mav.param_request_read_send(*s.target, name.encode(), -1)
        msg = s.pump(2.0, lambda m, n=name: m.get_type() == "PARAM_VALUE" and m.param_id == n)
        # PX4 carries an integer's bytes in the float (bytewise), ArduPilot the number
        value = param_from_wire(float(msg.param_value), msg.param_type, s.firmware == "px4") if msg is not None else None
        out[name] = ({"value": round(value, 6),
                      "type": m2.enums["MAV_PARAM_TYPE"][msg.param_type].name.removeprefix("MAV_PARAM_TYPE_")}
                     if msg is not None else {"value": None, "type": "absent"})
    return out


def _prearm_ok(s: Session) -> bool | None:
    """SYS_STATUS's pre-arm bit: ArduPilot sets it present and enabled, and healthy when the checks
    pass; PX4 sets it only in health, once ready (so its absence there means not ready)."""
    st = s.last.get("SYS_STATUS")
    if st is None:
        return None
    health_only = (ArduPilot() if s.firmware == "ardupilot" else PX4()).prearm_health_only  # the companion's rule
    if st.onboard_control_sensors_present & m2.MAV_SYS_STATUS_PREARM_CHECK or health_only:
        return bool(st.onboard_control_sensors_health & m2.MAV_SYS_STATUS_PREARM_CHECK)
    return None


def record(target: str, firmware: str = "auto", ready_timeout: float = 90.0, progress=None,  # noqa: ANN001
           loss_watch: float = 15.0, land_timeout: float = 40.0) -> dict:
    """Run the sequence against ``target`` (a pymavlink connection string) and return the record;
    ``loss_watch`` [s]: how long to watch after the setpoints stop; ``land_timeout`` [s]: how long to
    wait for the disarm after NAV_LAND (then it is forced)."""
    def say(text: str) -> None:
        s.step = text
        if progress is not None:
            progress(text)

    conn = mavutil.mavlink_connection(target, source_system=246, source_component=m2.MAV_COMP_ID_ONBOARD_COMPUTER,
                                      dialect="common", autoreconnect=False)
    s = Session(conn)
    rec: dict = {"target": target, "steps": {}}
    steps = rec["steps"]
    say("waiting for a heartbeat")
    hb = s.pump(60.0, lambda m: m.get_type() == "HEARTBEAT" and m.autopilot != m2.MAV_AUTOPILOT_INVALID)
    if hb is None:
        raise RuntimeError(f"no autopilot heartbeat from {target} in 60 s: is it running, and is this its endpoint?")
    s.target, s.hb, s.locked = (hb.get_srcSystem(), hb.get_srcComponent()), hb, True
    s.firmware = firmware if firmware != "auto" else (
        "ardupilot" if hb.autopilot == m2.MAV_AUTOPILOT_ARDUPILOTMEGA else "px4")
    rec["firmware"] = s.firmware
    steps["heartbeat"] = {"seconds": round(s.now(), 2), "autopilot": m2.enums["MAV_AUTOPILOT"][hb.autopilot].name,
                          "type": m2.enums["MAV_TYPE"][hb.type].name, "sysid": s.target[0], "compid": s.target[1],
                          **s.mode()}
    say("arming before the vehicle is ready")
    texts_before = len(s.statustext)
    ack = s.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    s.pump(1.0)
    steps["arm_before_ready"] = {"after_s": round(s.now(), 1), "ack": ack, "prearm_ok": _prearm_ok(s),
                                 "statustext": [t for _, t in s.statustext[texts_before:]][:10]}
    if ack == "ACCEPTED":  # it armed: leave it as it was
        s.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
    say("listening without asking (4.5 s)")
    steps["unasked_streams"] = s.rates(4.5)  # a 1-Hz stream needs 3 stamps in the window to have a rate
    say("reading parameters")
    steps["params"] = _params(s)
    say("asking for ATTITUDE and LOCAL_POSITION_NED at 100 Hz")
    acks = {name: s.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 10000.0)
            for name, mid in (("ATTITUDE", m2.MAVLINK_MSG_ID_ATTITUDE),
                              ("LOCAL_POSITION_NED", m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED))}
    got = s.rates(3.0)
    steps["set_message_interval"] = {"acks": acks, "rates": {k: got.get(k) for k in acks}}
    say(f"waiting for a local position and a healthy pre-arm bit (up to {ready_timeout:g} s)")
    start = s.now()
    position_at = prearm_at = None
    seen_bit = False  # the pre-arm bit in any of SYS_STATUS's present, enabled or health fields
    end = time.monotonic() + ready_timeout
    while time.monotonic() < end and (position_at is None or prearm_at is None):
        s.pump(0.5)
        st = s.last.get("SYS_STATUS")
        if st is not None:
            seen_bit |= bool((st.onboard_control_sensors_present | st.onboard_control_sensors_enabled
                              | st.onboard_control_sensors_health) & m2.MAV_SYS_STATUS_PREARM_CHECK)
        if position_at is None and "LOCAL_POSITION_NED" in s.last:
            position_at = round(s.now() - start, 1)
        if prearm_at is None and _prearm_ok(s) in (True, None) and position_at is not None:
            prearm_at = round(s.now() - start, 1)
    steps["readiness"] = {"local_position_after_s": position_at, "prearm_ok_after_s": prearm_at,
                          "prearm_bit_seen": seen_bit,
                          "statustext": sorted({t for _, t in s.statustext})[:20]}
    if position_at is None:
        rec["incomplete"] = f"no local position in {ready_timeout:g} s"
        return rec
    hover = 0.5
    if s.firmware == "px4":
        p = steps["params"].get("MPC_THR_HOVER")
        hover = p["value"] if isinstance(p, dict) else 0.5
    # ArduCopter's stock GUID_OPTIONS (0): thrust is a climb rate, 0.5 holds and 0.7 climbs; PX4: thrust
    climb = 0.7 if s.firmware == "ardupilot" else min(1.0, 1.15 * hover)
    say("offboard without setpoints")
    ack = s.command(m2.MAV_CMD_DO_SET_MODE, *s.offboard())
    s.pump(1.2)  # the heartbeats that follow (1 Hz) say which mode it is in
    steps["offboard_no_stream"] = {"ack": ack, **s.mode()}
    say("offboard after 1.5 s of setpoints")
    s.pump(1.5, setpoint=s.setpoint(hover))
    ack = s.command(m2.MAV_CMD_DO_SET_MODE, *s.offboard(), setpoint=s.setpoint(hover))
    s.pump(1.2, setpoint=s.setpoint(hover))
    steps["offboard"] = {"ack": ack, **s.mode()}
    say("arming")
    steps["arm"] = {"ack": s.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, setpoint=s.setpoint(hover))}
    s.pump(1.2, setpoint=s.setpoint(hover))
    steps["arm"].update(s.mode())
    say("climb, then hold")

    def z() -> float:
        lp = s.last.get("LOCAL_POSITION_NED")
        return -float(lp.z) if lp is not None else math.nan

    z0 = z()
    s.pump(2.0, setpoint=s.setpoint(climb))
    z1 = z()
    s.pump(2.0, setpoint=s.setpoint(0.5 if s.firmware == "ardupilot" else hover))
    z2 = z()
    steps["climb_hold"] = {"climb_thrust": round(climb, 3), "climb_m": round(z1 - z0, 2), "hold_m": round(z2 - z1, 2),
                           **s.mode()}
    say(f"setpoints stopped: watching for {loss_watch:g} s")
    changes, before = [], s.mode()
    start = s.now()
    end = time.monotonic() + loss_watch
    trace, next_trace = [], 0.0  # (seconds after the last setpoint, altitude [m]) every 0.5 s
    while time.monotonic() < end:
        s.pump(0.05)
        m = s.mode()
        if m != before:
            changes.append({"after_s": round(s.now() - start, 2), **m})
            before = m
        if s.now() - start >= next_trace:
            trace.append((round(s.now() - start, 2), round(z(), 2)))
            next_trace += 0.5
    steps["setpoint_loss"] = {"changes": changes, "altitude_m": round(z(), 2)}
    steps["unsupported_command"] = {"ack": s.command(UNSUPPORTED)}
    say("landing")
    ack = s.command(m2.MAV_CMD_NAV_LAND)
    start = s.now()
    disarmed = s.pump(land_timeout, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == s.target[1]
                      and not m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED)
    steps["land"] = {"ack": ack, "disarmed_after_s": round(s.now() - start, 1) if disarmed is not None else None}
    if disarmed is None:
        s.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
    rec["statustext"] = [t for _, t in s.statustext][:100]
    # pymavlink's common dialect may not know EVENT (2.4.50 does not): then none can be seen, and the
    # record says so instead of an empty list that would read as "none sent"
    rec["events"] = s.events[:200] if hasattr(m2, "MAVLink_event_message") else (
        "not decodable: this pymavlink's common dialect has no EVENT (410)")
    rec["altitude_after_loss_m"] = trace
    conn.close()
    return rec


def flatten(d: dict, prefix: str = "") -> dict[str, object]:
    """Nested keys joined with dots; a list of records (the mode changes) as ``key.0.field``, ...; an
    empty list stays a value."""
    out: dict[str, object] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                out.update(flatten(x, f"{key}.{i}."))
        else:
            out[key] = v
    return out


#: a key is a measurement (rates [Hz], times [s], altitudes [m]) if its last part ends so, or it is a rate
MEASURED_ENDINGS = ("_s", "_m", "seconds")
MEASURED_PARTS = ("rates", "unasked_streams")
#: [s] times read from HEARTBEATs: both autopilots send them at 1 Hz, so a mode change or a disarm is seen up
#: to a second after it happened (our SITL sends one at once)
HEARTBEAT_TIMED = ("setpoint_loss.changes.", "land.disarmed_after_s")
HEARTBEAT_PERIOD = 1.0


def measured(key: str) -> bool:
    parts = key.split(".")
    return parts[-1].endswith(MEASURED_ENDINGS) or any(p in MEASURED_PARTS for p in parts[:-1])


def same(key: str, a: object, b: object, rel: float = 0.2, abs_tol: float = 0.5) -> bool:
    """Equal; a measurement within ``rel`` of the larger or ``abs_tol`` (a heartbeat-timed one also within
    one heartbeat period more)."""
    if measured(key) and isinstance(a, (int, float)) and isinstance(b, (int, float)) \
            and not isinstance(a, bool) and not isinstance(b, bool):
        slack = HEARTBEAT_PERIOD if key.startswith(HEARTBEAT_TIMED) else 0.0
        return abs(a - b) <= max(abs_tol, rel * max(abs(a), abs(b))) + slack
    return a == b


#: keys that say when the client got to a step, not what the target did: left out of the diff
INFO = ("heartbeat.seconds", "arm_before_ready.after_s")


def diff(real: dict, ours: dict) -> list[tuple[str, object, object, bool]]:
    """Every behaviour of the real record beside ours: (key, real, ours, same)."""
    a, b = flatten(real["steps"]), flatten(ours["steps"])
    keep = lambda k: not k.endswith("statustext") and k not in INFO  # noqa: E731
    keys = [k for k in a if keep(k)] + [k for k in b if k not in a and keep(k)]
    return [(k, a.get(k, "—"), b.get(k, "—"), same(k, a.get(k), b.get(k))) for k in keys]
