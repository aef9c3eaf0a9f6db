"""uav-ctl against the PX4 personality before its checks pass, as real PX4 SITL answers right after boot
(docs/conformance/px4-752ecd3d.json): arming TEMPORARILY_REJECTED, no pre-arm bit in health. The companion
must wait it out and fly; the vehicle must hold the refusal until ``--ready-time`` of simulated time."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from sitl_sim.link import free_udp_port
from tools.processes import stop

BIN = Path(sys.executable).parent


def test_uav_ctl_waits_out_px4s_readiness_and_flies(tmp_path):
    vport, cport = free_udp_port(), free_udp_port()
    sitl_json, ctl_json = tmp_path / "sitl.json", tmp_path / "ctl.json"
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--firmware", "px4", "--ready-time", "4", "--scenario", "hover",
                             "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}", "--lockstep",
                             "--duration", "20", "--summary-json", str(sitl_json), "--quiet"])
    try:
        ctl = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "5",
                              "--no-zenoh", "--json", str(ctl_json)], capture_output=True, text=True, timeout=120)
        assert ctl.returncode == 0, ctl.stderr[-3000:]
        sitl.send_signal(signal.SIGTERM)
        sitl.wait(timeout=10)
    finally:
        stop(sitl, timeout=5)
    refused = [line for line in ctl.stderr.splitlines() if "arming refused (MAV_RESULT_TEMPORARILY_REJECTED)" in line]
    assert refused and "pre-arm checks failing" in refused[0], ctl.stderr[-2000:]
    assert "armed in offboard" in ctl.stderr
    d = json.loads(ctl_json.read_text())
    assert d["ticks"] >= 500
    # the scenario clock started only once the vehicle could arm: at or after 4 s of simulated time
    s = json.loads(sitl_json.read_text())
    assert s["scenario_time"] > 4.0 and s["sim_time"] - s["scenario_time"] >= 4.0, s
