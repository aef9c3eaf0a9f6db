"""Learner faults in a MAVLink flight: NaN telemetry (valid CRC) is refused at the boundary, an
injected bad gain is given up for the behaviour gain, and both the log and Zenoh say why at once."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from sitl_sim.link import free_tcp_port, free_udp_port
from tests.waiting import tcp_listening, wait_until

BIN = Path(sys.executable).parent



def _status_records(path: Path) -> list[dict]:
    with open(path, "rb") as fh:
        return [json.loads(m.data) for _, ch, m in make_reader(fh).iter_messages(topics=["/controller/status"])]


def test_nan_telemetry_and_a_bad_learned_gain_never_reach_the_actuators(tmp_path):
    vport, cport, up, down = free_udp_port(), free_udp_port(), free_udp_port(), free_udp_port()
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    # the watcher is stopped after the flight (SIGINT below); its own limit is only a backstop. A wall-clock
    # limit shorter than the flight cut the watch before the revert on a loaded CI machine (2 cores)
    watch = subprocess.Popen([str(BIN / "uav-watch"), "--listen", endpoint, "--json-lines", "--duration", "300"],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    proxy = subprocess.Popen([str(BIN / "uav-faultproxy"), "--up", str(up), "--down", str(down), "--vehicle", str(vport),
                              "--companion", str(cport), "--up-nan", "0.03", "--seed", "5",
                              "--json", str(tmp_path / "proxy.json")], stderr=subprocess.DEVNULL)
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{up}",
                             "--lockstep", "--quiet", "--summary-json", str(tmp_path / "sitl.json")])
    log, out = tmp_path / "flight.mcap", tmp_path / "ctl.json"
    # the watcher listens first; uav-ctl finds the port taken and connects to it
    wait_until(lambda: tcp_listening(zport), f"uav-watch listening on TCP {zport}", procs=(watch,))
    try:
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "30",
                              "--learner", "paper", "--inject-gain-fault", "attitude:-1", "--log", str(log), "--zenoh-listen", endpoint,
                              "--json", str(out)], capture_output=True, text=True, timeout=120)
    finally:
        for p in (sitl, proxy):
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=10)
        watch.send_signal(signal.SIGINT)
        watched, _ = watch.communicate(timeout=20)
    assert res.returncode == 0, res.stderr
    s = json.loads(out.read_text())
    assert s["exit_reason"] == "duration reached" and s["scenario_s"] >= 29.9  # the flight went on
    poisoned = json.loads((tmp_path / "proxy.json").read_text())["up"]["nan_fields"]
    read = {f"ATTITUDE.{f}" for f in ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")} | \
        {f"LOCAL_POSITION_NED.{f}" for f in ("x", "y", "z", "vx", "vy", "vz")}
    in_read = sum(n for k, n in poisoned.items() if k in read)
    assert sum(poisoned.values()) > 50 and in_read > 10
    # refused at the MAVLink boundary: the samples poisoned in a field the companion reads, and only
    # those (the other poisoned frames hit fields it does not read). A poisoned sample can arrive while
    # the companion is not yet (or no longer) reading telemetry, as many as its start-up takes: measured
    # 38 of 39, and 39 of 42 in a clean-clone make test (2026-12-22), so the bound is a share, not a count
    assert 0.8 * in_read <= s["telemetry_dropped"] <= in_read and s["unsafe_outputs"] == 0
    events = [e["event"] for e in s["learner_events"]]
    assert any(e.startswith("position: learned policy validated") for e in events)
    assert any(e.startswith("attitude: fault injected") for e in events)
    reverted = [e for e in events if e.startswith("attitude: learned policy misbehaved")]
    assert reverted and "running cost" in reverted[0]
    assert s["attitude"]["status"] == "reverted", events
    # the position game keeps its learned gain, or gives it up too *after* the attitude game did: the faulty
    # attitude gain also drives the position error up, and the position watch cannot tell whose gain caused it
    # (seen in 2 of 4 runs on this loaded 2-core machine, 2026-12-22; the proxy's timing makes the flight vary)
    assert s["position"]["status"] in ("learned", "reverted"), events
    if s["position"]["status"] == "reverted":
        position_reverted = [e for e in events if e.startswith("position: learned policy misbehaved")]
        assert position_reverted and events.index(position_reverted[0]) > events.index(reverted[0]), events
    assert "restored" in res.stderr  # said on the terminal
    # the log and Zenoh carry the same sentence, at the moment it happened
    logged = [r["event"] for r in _status_records(log) if "event" in r]
    assert reverted[0] in logged
    msgs = [json.loads(line) for line in watched.splitlines() if line.startswith("{")]
    zenoh_events = [m.get("event") for m in msgs if m.get("key") == "uav/1/status"]
    assert reverted[0] in zenoh_events
    # nothing the vehicle was sent was invalid
    assert json.loads((tmp_path / "sitl.json").read_text())["links"]["offboard"]["rejected_fields"] == 0


def test_without_excitation_the_log_says_why_the_behaviour_policy_stays(tmp_path):
    vport, cport = free_udp_port(), free_udp_port()
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             "--lockstep", "--quiet"])
    log, out = tmp_path / "flight.mcap", tmp_path / "ctl.json"
    try:
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "23",
                              "--learner", "paper", "--explore-scale", "0", "--log", str(log), "--no-zenoh", "--quiet", "--json", str(out)],
                             capture_output=True, text=True, timeout=120)
    finally:
        sitl.send_signal(signal.SIGTERM)
        sitl.wait(timeout=10)
    assert res.returncode == 0, res.stderr
    s = json.loads(out.read_text())
    assert s["exit_reason"] == "duration reached" and s["position"]["status"] == "collecting"
    last = _status_records(log)[-1]["learners"]
    assert all("excitation" in line and "below" in line for line in last), last
