"""A real-time flight through the fault proxy (10 % loss, 20 ± 10 ms delay both ways, a garbage flood
at both ports) completes, and its J̄₁ stays within 30 % of the same flight on a clean link."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_sim.link import free_udp_port

BIN = Path(sys.executable).parent



def _flight(tmp_path: Path, name: str, faulty: bool) -> dict:
    vport, cport = free_udp_port(), free_udp_port()
    procs = []
    remote = cport
    if faulty:
        up, down = free_udp_port(), free_udp_port()
        procs.append(subprocess.Popen([str(BIN / "uav-faultproxy"), "--up", str(up), "--down", str(down), "--vehicle",
                                       str(vport), "--companion", str(cport), "--both-loss", "0.1", "--both-delay",
                                       "0.02", "--both-jitter", "0.01", "--garbage-rate", "50", "--seed", "3",
                                       "--json", str(tmp_path / f"{name}_proxy.json")], stderr=subprocess.DEVNULL))
        remote = up
    procs.append(subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote",
                                   f"127.0.0.1:{remote}", "--duration", "30", "--quiet"]))
    out = tmp_path / f"{name}.json"
    try:
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "12",
                              "--controller", "gare-hinf", "--quiet", "--no-zenoh", "--json", str(out)],
                             capture_output=True, text=True, timeout=90)
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=10)
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text())


def test_lossy_delayed_flooded_link_flight_completes_close_to_the_clean_one(tmp_path):
    clean = _flight(tmp_path, "clean", False)
    faulty = _flight(tmp_path, "faulty", True)
    assert faulty["exit_reason"] == "duration reached" and faulty["scenario_s"] >= 11.9
    assert faulty["J1"] == pytest.approx(clean["J1"], rel=0.30)
    assert faulty["link"]["garbage_bytes"] > 0 or faulty["link"]["bad_frames"] > 0  # the flood arrived, was skipped
    proxy = json.loads((tmp_path / "faulty_proxy.json").read_text())
    assert proxy["up"]["lost"] > 0 and proxy["down"]["lost"] > 0 and proxy["up"]["garbage_sent"] > 0


def test_a_two_second_blackout_fails_safe_and_the_flight_resumes(tmp_path):
    vport, cport, up, down = free_udp_port(), free_udp_port(), free_udp_port(), free_udp_port()
    proxy = subprocess.Popen([str(BIN / "uav-faultproxy"), "--up", str(up), "--down", str(down), "--vehicle", str(vport),
                              "--companion", str(cport), "--both-blackout", "9+2"], stderr=subprocess.DEVNULL)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    sitl_summary = tmp_path / "sitl.json"
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{up}",
                             "--gcs", f"127.0.0.1:{gcs.getsockname()[1]}", "--summary-json", str(sitl_summary), "--quiet"])
    out = tmp_path / "ctl.json"
    try:
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "16",
                              "--controller", "gare-hinf", "--no-zenoh", "--json", str(out)],
                             capture_output=True, text=True, timeout=90)
    finally:
        for p in (sitl, proxy):
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=10)
        gcs.close()
    assert res.returncode == 0, res.stderr
    d = json.loads(out.read_text())
    assert d["resumed"] >= 1 and d["telemetry_timeouts"] >= 1  # the controller's time-out handling, then resume
    assert d["exit_reason"] == "duration reached"
    assert "offboard control resumed" in res.stderr
    assert json.loads(sitl_summary.read_text())["failsafes"] == 1  # the vehicle's failsafe engaged (its text was lost)
