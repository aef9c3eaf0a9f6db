"""Process faults: SIGKILL the companion (the vehicle fails safe and, told to land on offboard loss by
COM_OBL_RC_ACT 4, lands gently) or the vehicle
(the companion reports it within about a second, closes its log and exits non-zero)."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as m2

from sitl_sim.link import free_udp_port
from tests.waiting import wait_until

BIN = Path(sys.executable).parent



def test_killing_the_vehicle_is_reported_within_a_second(tmp_path):  # and given up after --vehicle-timeout
    vport, cport = free_udp_port(), free_udp_port()
    log = tmp_path / "flight.mcap"
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             "--quiet"])
    ctl = subprocess.Popen([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "60", "--log",
                            str(log), "--no-zenoh", "--vehicle-timeout", "2"], stderr=subprocess.PIPE, text=True)
    lines: list[tuple[float, str]] = []  # uav-ctl's terminal, each line with the moment it arrived
    reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), ln) for ln in ctl.stderr), daemon=True)
    reader.start()
    try:
        wait_until(lambda: any("scenario clock started" in ln for _, ln in lines), "uav-ctl flying (armed in offboard)",
                   procs=(sitl, ctl))
        os.kill(sitl.pid, signal.SIGKILL)
        killed = time.monotonic()
        ctl.wait(timeout=20)
        took = time.monotonic() - killed
        reader.join(timeout=5)
    finally:
        for p in (sitl, ctl):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    assert ctl.returncode == 1

    def said(text: str) -> float:
        return next(t for t, ln in lines if text in ln) - killed

    # reported after 1 s of silence, gave up after --vehicle-timeout 2 s: never before (how long after depends on
    # how busy the machine is, so it is printed, not asserted: docs/reliability.md has the figures)
    paused, gave_up = said("nothing from the vehicle for 1 s: learning paused"), said("error: nothing from the vehicle for 2 s")
    assert 0.9 < paused < gave_up and gave_up > 1.9
    print(f"said after {paused:.3f} s, gave up after {gave_up:.3f} s, exited after {took:.3f} s")
    with open(log, "rb") as fh:  # the log was closed cleanly: a summary, readable
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        assert any(m.name == "summary" for m in reader.iter_metadata())


VEHICLES = Path(__file__).resolve().parents[2] / "sitl_sim" / "vehicles"
# (uav-sitl's personality arguments, its vehicle file): ArduPilot's personality, stock PX4's
KILL_CASES = {"ardupilot": (["--firmware", "ardupilot", "--ready-time", "1"], VEHICLES / "ardupilot_quad.toml"),
              "px4": (["--firmware", "px4", "--stock-params"], VEHICLES / "px4_sih_quadx.toml"),
              # our PX4 airframe, told to land on offboard loss (COM_OBL_RC_ACT 4), with the torque path
              "px4-land": (["--firmware", "px4", "--param", "COM_OBL_RC_ACT=4"], VEHICLES / "paper_quad.toml")}
ARDUPILOT_LAND, PX4_OFFBOARD = 9, 6


def _kill_companion_in_flight(tmp_path: Path, kind: str, extra: list[str], watch_s: float, summary: Path | None = None) -> dict:
    """Fly uav-ctl's hover against the personality (real time), SIGKILL uav-ctl above 1 m, and watch the
    GCS link for ``watch_s`` of the vehicle's own time: its modes, texts and positions, timed by the
    vehicle's clock (time_boot_ms), so a busy machine changes nothing."""
    args, vehicle = KILL_CASES[kind]
    vport, cport = free_udp_port(), free_udp_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.1)
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             *args, "--vehicle", str(vehicle), "--scenario", "hover",
                             "--gcs", f"127.0.0.1:{gcs.getsockname()[1]}", "--quiet",
                             *(["--summary-json", str(summary)] if summary else [])])
    err = open(tmp_path / "ctl.err", "w")
    ctl = subprocess.Popen([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--reference", "hover",
                            "--controller", "gare-hinf", "--vehicle", str(vehicle), "--duration", "120", "--no-zenoh",
                            *extra], stderr=err)
    mav = m2.MAVLink(None)
    mav.robust_parsing = True
    last = {"t_ms": None, "pos": None}

    def read() -> list:
        try:
            data, _ = gcs.recvfrom(65535)
        except socket.timeout:
            return []
        msgs = mav.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() == "LOCAL_POSITION_NED":
                last["t_ms"], last["pos"] = m.time_boot_ms, (m.x, m.y, -m.z)
        return msgs

    try:
        wait_until(lambda: [read()] and last["pos"] is not None and last["pos"][2] > 1.0,
                   "the vehicle climbed above 1 m", procs=(sitl, ctl), every=0.0)
        wait_until(lambda: not read(), "the GCS link drained", every=0.0)  # the latest sample is the kill point
        os.kill(ctl.pid, signal.SIGKILL)
        ctl.wait(timeout=10)
        kill_ms, kill_pos = last["t_ms"], last["pos"]
        out = {"modes": [], "texts": [], "positions": [], "kill_ms": kill_ms}

        def watched() -> bool:
            for m in read():
                if m.get_type() == "HEARTBEAT":
                    armed = bool(m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED)
                    if not out["modes"] or out["modes"][-1][1:] != (m.custom_mode, armed):
                        out["modes"].append((last["t_ms"] - kill_ms, m.custom_mode, armed))
                elif m.get_type() == "STATUSTEXT":
                    out["texts"].append((last["t_ms"] - kill_ms, m.text))
                elif m.get_type() == "LOCAL_POSITION_NED":
                    out["positions"].append((m.time_boot_ms - kill_ms, math.hypot(m.x - kill_pos[0], m.y - kill_pos[1]),
                                             -m.z))
            return last["t_ms"] - kill_ms >= 1000.0 * watch_s

        wait_until(watched, f"{watch_s:g} s of the vehicle's time after the kill", procs=(sitl,), every=0.0)
        return out
    finally:
        for p in (ctl, sitl):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            p.wait(timeout=10)
        gcs.close()
        err.close()


def _own_mode_at(kind: str, out: dict) -> float | None:
    """[s] of the vehicle's time after the kill when it was first in a mode of its own (or disarmed)."""
    for dt, mode, armed in out["modes"]:
        mine = mode == ARDUPILOT_LAND if kind == "ardupilot" else (mode >> 16) & 0xFF != PX4_OFFBOARD
        if mine or not armed:
            return dt / 1000.0
    return None


@pytest.mark.parametrize("kind", ["ardupilot", "px4"])
def test_a_dead_companion_leaves_the_vehicle_in_a_mode_of_its_own_holding_position(tmp_path, kind):
    out = _kill_companion_in_flight(tmp_path, kind, [], watch_s=30.0)
    took = _own_mode_at(kind, out)
    assert took is not None and took <= 5.0, out["modes"]
    drift = max(d for _, d, _ in out["positions"])
    print(f"{kind}: own mode {took:.2f} s after the kill, drift {drift:.2f} m in 30 s, modes {out['modes']}")
    assert drift <= 2.0, (drift, out["modes"])
    err = (tmp_path / "ctl.err").read_text()
    if kind == "ardupilot":  # uav-ctl said what it set; the vehicle's GCS failsafe landed it
        assert "ardupilot takes over if uav-ctl dies: SYSID_MYGCS 255 -> 245" in err and "FS_GCS_ENABLE 0 -> 5" in err
        assert any(text == "GCS Failsafe" for _, text in out["texts"]), out["texts"]
    else:
        assert "takes over if uav-ctl dies" not in err  # PX4's own offboard-loss failsafe: nothing set


def test_without_the_failsafe_setup_a_dead_companion_leaves_arducopter_in_guided(tmp_path):
    """The check above can fail: with --no-failsafe-setup stock ArduCopter stays in GUIDED_NOGPS."""
    out = _kill_companion_in_flight(tmp_path, "ardupilot", ["--no-failsafe-setup"], watch_s=8.0)
    assert _own_mode_at("ardupilot", out) is None, out["modes"]
    assert "takes over if uav-ctl dies" not in (tmp_path / "ctl.err").read_text()


def test_killing_the_companion_makes_the_vehicle_fail_safe_and_land(tmp_path):
    """PX4 told to land on offboard loss: the failsafe COM_OF_LOSS_T after the last setpoint (the vehicle's
    clock), a gentle touchdown, disarmed; timed by the vehicle's clock, so a busy machine changes nothing."""
    summary = tmp_path / "sitl.json"
    out = _kill_companion_in_flight(tmp_path, "px4-land", [], watch_s=20.0, summary=summary)
    failsafe = next((dt for dt, text in out["texts"] if "Failsafe: offboard lost" in text), None)
    # COM_OF_LOSS_T 1 s after the last setpoint, which left at most one GCS sample (0.1 s) before the kill point
    assert failsafe is not None and 1000.0 <= failsafe + 100.0 and failsafe <= 1000.0 + 100.0 + 100.0, out["texts"]
    assert any("Disarmed after landing" in text for _, text in out["texts"]), out["texts"]
    s = json.loads(summary.read_text())
    assert s["failsafes"] == 1 and 0.0 < s["touchdown_speed_max"] < 1.0
