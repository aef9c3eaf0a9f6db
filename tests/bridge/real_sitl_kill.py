"""Run inside a private network namespace (tests/bridge/test_real_autopilots.py): start a real SITL and
uav-ctl, SIGKILL uav-ctl after 25 s of figure eight, and watch for 30 s through the autopilot's second
MAVLink port what the vehicle does without its companion (uav-ctl arranged ArduCopter's GCS failsafe). Prints one JSON line; every process started is stopped by its id.

    python -m tests.bridge.real_sitl_kill ardupilot|px4 WORKDIR
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

from tests.waiting import tcp_listening, wait_until
from tools.processes import stop

BIN = Path(sys.executable).parent


def _start(kind: str, wd: Path) -> tuple[subprocess.Popen, str, str]:
    if kind == "ardupilot":
        cmd = [os.environ["UAV_ARDUPILOT_SITL"], "--model", "quad", "--speedup", "1", "--defaults",
               os.environ["UAV_ARDUPILOT_DEFAULTS"], "-w"]
        return subprocess.Popen(cmd, cwd=wd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), \
            "tcp:127.0.0.1:5760", "tcp:127.0.0.1:5762"  # SERIAL0 for uav-ctl, SERIAL1 to watch
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
    cmd = [os.environ["UAV_PX4_SITL"], "-d", "-w", str(wd / "px4"), os.environ["UAV_PX4_ETC"]]
    return subprocess.Popen(cmd, cwd=wd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env), \
        "udpin:0.0.0.0:14540", "udpin:0.0.0.0:14550"  # the offboard link, and the ground-station link


def main() -> int:
    kind, wd = sys.argv[1], Path(sys.argv[2])
    sitl, ctl_ep, watch_ep = _start(kind, wd)
    err = open(wd / "ctl.err", "w")
    ctl = subprocess.Popen([str(BIN / "uav-ctl"), "--connect", ctl_ep, "--duration", "120", "--controller", "r3f2-irl-ff",
                            "--no-zenoh"], stderr=err, stdout=subprocess.DEVNULL)
    out: dict = {"kind": kind}
    try:
        if watch_ep.startswith("tcp:"):  # a SITL's second serial port: connect once it listens (udpin binds here)
            port = int(watch_ep.rsplit(":", 1)[1])
            wait_until(lambda: tcp_listening(port), f"the SITL listening on TCP {port}", procs=(sitl, ctl))
        watch = mavutil.mavlink_connection(watch_ep, source_system=250, source_component=190, dialect="common")
        if kind == "ardupilot":  # SERIAL1 sends nothing until asked
            watch.wait_heartbeat(timeout=30)
            # LOCAL_POSITION_NED at 10 Hz (HEARTBEAT comes anyway)
            watch.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 1e5, 0, 0, 0, 0, 0)
        flying_since = None
        end = time.monotonic() + 150
        while time.monotonic() < end and flying_since is None:
            text = (wd / "ctl.err").read_text()
            if "scenario clock started" in text:
                flying_since = time.monotonic()
            elif ctl.poll() is not None:
                out["error"] = "uav-ctl exited before flying: " + text[-500:]
                return _report(out)
            watch.recv_match(blocking=True, timeout=0.2)
        fly_end = time.monotonic() + 25.0  # 25 s of figure eight, the watch link kept drained
        while time.monotonic() < fly_end:
            watch.recv_match(blocking=True, timeout=0.05)
        while watch.recv_match(blocking=False) is not None:
            pass  # nothing older than the kill is read after it
        os.kill(ctl.pid, signal.SIGKILL)
        killed = time.monotonic()
        ctl.wait(timeout=10)
        modes, armed_log, pos = [], [], []
        while time.monotonic() - killed < 30.0:
            m = watch.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
                continue
            t = time.monotonic() - killed
            if m.get_type() == "HEARTBEAT":
                name = mavutil.mode_string_v10(m)
                armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if not modes or modes[-1][1] != name:
                    modes.append((round(t, 2), name))
                if not armed_log or armed_log[-1][1] != armed:
                    armed_log.append((round(t, 2), armed))
            else:
                pos.append((t, m.x, m.y, m.z, m.vx, m.vy, m.vz))
        out["modes_after_kill"] = modes
        out["armed_after_kill"] = armed_log
        if pos:
            out["max_horizontal_speed"] = max(math.hypot(p[4], p[5]) for p in pos)
            out["max_distance_from_kill_point"] = max(math.hypot(p[1] - pos[0][1], p[2] - pos[0][2]) for p in pos)
            out["altitude_at_kill"], out["altitude_end"] = -pos[0][3], -pos[-1][3]
            out["max_climb_rate"] = max(-p[6] for p in pos)
            # [s after the kill, north, east m from the kill point] every 0.1 s: the drift after the autopilot
            # took over (tests/bridge/test_real_autopilots.py)
            out["track"], last = [], -1.0
            for p in pos:
                if p[0] - last >= 0.1:
                    last = p[0]
                    out["track"].append((round(p[0], 2), round(p[1] - pos[0][1], 3), round(p[2] - pos[0][2], 3)))
        out["ctl_terminal"] = [ln for ln in (wd / "ctl.err").read_text().splitlines() if "takes over if" in ln]
        return _report(out)
    finally:
        stop(ctl, sitl)
        err.close()


def _report(out: dict) -> int:
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
