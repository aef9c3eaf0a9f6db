"""A real-time flight through the fault proxy (10 % loss, 20 ± 10 ms delay both ways, a garbage flood
at both ports) completes, and once the opening transient is over it tracks as well as the same flight on
a clean link (RMS position error after 10 s within 25 % of the clean flight's). J̄₁ would not do: 95 %
of it is the first 3 s, so it cannot see a fault that doubles the error later."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
import signal
import socket
import subprocess
import sys
from pathlib import Path

from sitl_sim.link import free_udp_port

BIN = Path(sys.executable).parent
DURATION = 20.0  # [s]: the transient is over by ~10 s (position error 0.09 m at 10-11 s, 0.08-0.09 m after)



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
                                   f"127.0.0.1:{remote}", "--duration", f"{DURATION + 10:g}", "--quiet"]))
    out = tmp_path / f"{name}.json"
    try:
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", f"{DURATION:g}",
                              "--controller", "gare-hinf", "--quiet", "--no-zenoh", "--json", str(out)],
                             capture_output=True, text=True, timeout=90)
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=10)
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text())


def test_lossy_delayed_flooded_link_flight_completes_close_to_the_clean_one(tmp_path):
    # the two real-time flights at once (each mostly waits for its clock): half the wall time
    with ThreadPoolExecutor(max_workers=2) as pool:
        clean_f = pool.submit(_flight, tmp_path, "clean", False)
        faulty_f = pool.submit(_flight, tmp_path, "faulty", True)
        clean, faulty = clean_f.result(), faulty_f.result()
    assert faulty["exit_reason"] == "duration reached" and faulty["scenario_s"] >= DURATION - 0.1
    assert faulty["resumed"] == 0 and faulty["telemetry_timeouts"] == 0  # never lost offboard or telemetry
    # RMS position error over 10-20 s, measured: clean 0.0849 m (3 flights, all alike), faulty 0.0818-0.0852 m
    # (4 flights, 0.96-1.00x clean): 1.25x leaves room for that spread and fails an error doubled after the
    # transient. It also fails when the ARM ACK is lost (3 of 22 faulty 12- and 20-s flights: uav-ctl says
    # "arming refused (result 4); retrying" and starts its clock 1 s or more after the vehicle was armed,
    # which has flown neutral setpoints, tilted, since: 0.16-1.4 m, J1 400-4000), as the old J1 check did;
    # mended in bridge/companion.py (an unanswered arm keeps its tick: tests/bridge/test_arming.py), not
    # allowed by this bound
    assert faulty["rms_pos_after_10s"] <= 1.25 * clean["rms_pos_after_10s"], (
        faulty["rms_pos_after_10s"], clean["rms_pos_after_10s"], faulty["J1"], clean["J1"])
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
