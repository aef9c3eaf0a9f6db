"""Process faults: SIGKILL the companion (the vehicle fails safe and, told to land on offboard loss by
COM_OBL_RC_ACT 4, lands gently) or the vehicle
(the companion reports it within about a second, closes its log and exits non-zero)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as m2

from sitl_sim.link import free_udp_port
from tests.waiting import wait_until

BIN = Path(sys.executable).parent



def test_killing_the_companion_makes_the_vehicle_fail_safe_and_land(tmp_path):
    vport, cport = free_udp_port(), free_udp_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.1)
    summary = tmp_path / "sitl.json"
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             "--model", "rigid", "--scenario", "hover", "--gcs", f"127.0.0.1:{gcs.getsockname()[1]}",
                             "--param", "COM_OBL_RC_ACT=4", "--summary-json", str(summary), "--quiet"])
    ctl = subprocess.Popen([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--reference", "hover",
                            "--controller", "gare-hinf", "--duration", "60", "--quiet", "--no-zenoh"])
    mav = m2.MAVLink(None)
    mav.robust_parsing = True
    try:
        # connect, arm, climb towards the 2-m hover point: killed once the GCS link shows it above 1 m
        def airborne() -> bool:
            try:
                data, _ = gcs.recvfrom(65535)
            except socket.timeout:
                return False
            return any(m.get_type() == "LOCAL_POSITION_NED" and m.z < -1.0 for m in mav.parse_buffer(data) or [])

        wait_until(airborne, "the vehicle climbed above 1 m", procs=(sitl, ctl), every=0.0)
        os.kill(ctl.pid, signal.SIGKILL)
        killed = time.monotonic()
        ctl.wait(timeout=10)
        failsafe_at = disarmed = None
        end = time.monotonic() + 20
        while time.monotonic() < end and disarmed is None:
            try:
                data, _ = gcs.recvfrom(65535)
            except socket.timeout:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() == "STATUSTEXT":
                    if "Failsafe: offboard lost" in msg.text and failsafe_at is None:
                        failsafe_at = time.monotonic()
                    if "Disarmed after landing" in msg.text:
                        disarmed = time.monotonic()
        assert failsafe_at is not None and disarmed is not None
        assert failsafe_at - killed <= 1.0 + 0.2 + 0.1  # COM_OF_LOSS_T + 0.2 s (+ this reader's poll)
    finally:
        sitl.send_signal(signal.SIGTERM)
        sitl.wait(timeout=10)
        if ctl.poll() is None:
            ctl.kill()
        gcs.close()
    s = json.loads(summary.read_text())
    assert s["failsafes"] == 1 and 0.0 < s["touchdown_speed_max"] < 1.0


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

    # reported after 1 s of silence (+ the loop's poll and the pipe), gave up after --vehicle-timeout 2 s
    assert 0.9 < said("nothing from the vehicle for 1 s: learning paused") < 1.0 + 0.3
    assert 1.9 < said("error: nothing from the vehicle for 2 s") < 2.0 + 0.3
    print(f"said after {said('nothing from the vehicle for 1 s'):.3f} s, gave up after {said('error:'):.3f} s, exited after {took:.3f} s")
    assert took < 2.0 + 1.5  # the rest is closing the log
    with open(log, "rb") as fh:  # the log was closed cleanly: a summary, readable
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        assert any(m.name == "summary" for m in reader.iter_metadata())
