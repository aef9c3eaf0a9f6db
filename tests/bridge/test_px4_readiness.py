"""uav-ctl against the PX4 personality before its checks pass, as real PX4 SITL answers right after boot
(docs/conformance/px4-752ecd3d.json): arming TEMPORARILY_REJECTED, no pre-arm bit in health. The companion
must wait it out and fly; the vehicle must hold the refusal until ``--ready-time`` of simulated time."""

from __future__ import annotations

import json

from tests.sitl_pair import fly_against_sitl, udp_link


def test_uav_ctl_waits_out_px4s_readiness_and_flies(tmp_path):
    link, connect = udp_link()
    sitl_json, ctl_json = tmp_path / "sitl.json", tmp_path / "ctl.json"
    ctl = fly_against_sitl(["--firmware", "px4", "--ready-time", "4", "--scenario", "hover", *link, "--lockstep",
                            "--duration", "20", "--summary-json", str(sitl_json), "--quiet"],
                           ["--connect", connect, "--duration", "5", "--no-zenoh", "--json", str(ctl_json)], timeout=120)
    refused = [line for line in ctl.stderr.splitlines() if "arming refused (MAV_RESULT_TEMPORARILY_REJECTED)" in line]
    assert refused and "pre-arm checks failing" in refused[0], ctl.stderr[-2000:]
    assert "armed in offboard" in ctl.stderr
    d = json.loads(ctl_json.read_text())
    assert d["ticks"] >= 500
    # the scenario clock started only once the vehicle could arm: at or after 4 s of simulated time
    s = json.loads(sitl_json.read_text())
    assert s["scenario_time"] > 4.0 and s["sim_time"] - s["scenario_time"] >= 4.0, s
