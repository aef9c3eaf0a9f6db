"""A minimal MAVLink companion (plain pymavlink, no project imports) that flies a scripted hover.

It does what any offboard client of PX4 must: wait for the heartbeat, read MPC_THR_HOVER, ask for
LOCAL_POSITION_NED at 100 Hz (PX4 sends 30 Hz unasked), set COM_OBL_RC_ACT to 4 (land when offboard is
lost; PX4's default 0 holds in position mode), stream SET_ATTITUDE_TARGET (> 2 Hz) before asking for
OFFBOARD, arm, climb to an altitude and hold it with a PD loop on thrust, then stop sending and watch
the vehicle fail safe and land. Each setpoint
is stamped with the time_boot_ms of the telemetry it answers, so it also drives a lockstep SITL.
Used by ``make demo`` until the game-theoretic controller exists, and by the tests.
"""

from __future__ import annotations

import math
import os
import struct
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # before mavutil is imported: MAVLink 2 framing
from pymavlink import mavutil  # noqa: E402

PX4_OFFBOARD = 6 << 16
ONBOARD_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


@dataclass
class HoverLog:
    """What the client saw: samples (t [s], altitude up [m]) and STATUSTEXT with their times."""

    samples: list[tuple[float, float]] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    hover_thrust: float = float("nan")
    stopped_at: float | None = None
    failsafe_at: float | None = None
    landed_at: float | None = None
    disarmed_at: float | None = None


def fly_hover(
    connect: str,
    altitude: float = 2.0,
    hover_s: float = 10.0,
    watch_s: float = 15.0,
    timeout: float = 60.0,
    progress: bool = False,
) -> HoverLog:
    """Fly: stream, OFFBOARD, arm, climb to ``altitude`` [m], hold ``hover_s``, stop, watch the failsafe."""
    log = HoverLog()
    conn = mavutil.mavlink_connection(connect, source_system=245, source_component=ONBOARD_COMPID, dialect="common")
    wall0 = time.monotonic()
    try:
        hb = conn.wait_heartbeat(timeout=10)
        if hb is None:
            raise TimeoutError(f"no HEARTBEAT on {connect} within 10 s: is the vehicle running?")
        sysid, compid = conn.target_system, conn.target_component
        conn.mav.command_long_send(sysid, compid, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10000, 0, 0, 0, 0, 0)
        # PX4 takes an INT32 parameter's bytes in the float field (its "bytewise" encoding)
        land = struct.unpack("<f", struct.pack("<i", 4))[0]
        conn.mav.param_set_send(sysid, compid, b"COM_OBL_RC_ACT", land, mavutil.mavlink.MAV_PARAM_TYPE_INT32)
        conn.mav.param_request_read_send(sysid, compid, b"MPC_THR_HOVER", -1)
        hover = None
        state = {"z": 0.0, "vz": 0.0, "t_ms": None}
        phase = "stream"
        t_first = None
        t_climb = None
        sent_mode = sent_arm = False
        last_answered = -1
        while time.monotonic() - wall0 < timeout:
            msg = conn.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "PARAM_VALUE" and msg.param_id.rstrip("\x00") == "MPC_THR_HOVER":
                hover = float(msg.param_value)
                log.hover_thrust = hover
            elif kind == "STATUSTEXT":
                t = (state["t_ms"] or 0) / 1000.0
                text = msg.text.rstrip("\x00")
                log.texts.append((t, text))
                if progress:
                    print(f"  [{t:7.2f} s] vehicle: {text}", flush=True)
                if "Failsafe" in text and log.failsafe_at is None and log.stopped_at is not None:
                    log.failsafe_at = t
                if "Landing detected" in text and log.landed_at is None:
                    log.landed_at = t
                if "Disarmed" in text and log.stopped_at is not None:
                    log.disarmed_at = t
                    break
            elif kind == "LOCAL_POSITION_NED":
                state["z"], state["vz"] = -msg.z, -msg.vz
                state["t_ms"] = msg.time_boot_ms
                t = msg.time_boot_ms / 1000.0
                log.samples.append((t, state["z"]))
                if phase == "watch":
                    if t - (log.stopped_at or t) > watch_s:
                        break
                    continue
                if hover is None:
                    conn.mav.param_request_read_send(sysid, compid, b"MPC_THR_HOVER", -1)
                    hover = 0.5 if msg.time_boot_ms > 5000 else None  # assume 50 % if the vehicle has no param
                    if hover is None:
                        continue
                if msg.time_boot_ms == last_answered:
                    continue
                last_answered = msg.time_boot_ms
                t_first = t if t_first is None else t_first
                # PD on altitude through thrust; level attitude, heading north (NED quaternion identity)
                target = altitude if phase in ("climb", "hover") else 0.0
                acc = 1.5 * (target - state["z"]) - 2.0 * state["vz"]
                thrust = 0.0 if phase == "stream" else min(max(hover * (1.0 + acc / 9.8), 0.0), 1.0)
                conn.mav.set_attitude_target_send(
                    msg.time_boot_ms, sysid, compid, 0b00000111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust
                )
                if phase == "stream" and t - t_first >= 1.2 and not sent_mode:
                    conn.mav.command_long_send(
                        sysid, compid, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, math.nan, math.nan, math.nan, math.nan
                    )
                    sent_mode = True
                elif sent_mode and not sent_arm and (hb_mode(conn) == PX4_OFFBOARD):
                    conn.mav.command_long_send(
                        sysid, compid, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, math.nan, math.nan, math.nan, math.nan, math.nan
                    )
                    sent_arm = True
                elif sent_arm and phase == "stream" and conn.motors_armed():
                    phase, t_climb = "climb", t
                    if progress:
                        print(f"  [{t:7.2f} s] client: armed in OFFBOARD, climbing to {altitude:g} m", flush=True)
                elif phase == "climb" and abs(state["z"] - altitude) < 0.05 and abs(state["vz"]) < 0.05:
                    phase, t_climb = "hover", t
                    if progress:
                        print(f"  [{t:7.2f} s] client: at {state['z']:.2f} m, hovering for {hover_s:g} s", flush=True)
                elif phase == "hover" and t - (t_climb or t) >= hover_s:
                    phase = "watch"
                    log.stopped_at = t
                    if progress:
                        print(f"  [{t:7.2f} s] client: stopped sending setpoints; the vehicle must fail safe", flush=True)
        return log
    finally:
        conn.close()


def hb_mode(conn: mavutil.mavfile) -> int | None:
    """custom_mode of the last HEARTBEAT seen from the vehicle."""
    hb = conn.messages.get("HEARTBEAT")
    return None if hb is None else int(hb.custom_mode)
