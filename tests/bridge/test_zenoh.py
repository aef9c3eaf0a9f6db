"""Live telemetry: a second process subscribes over Zenoh during a flight (free ports, no scouting)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from controller.games import NominalModel, attitude_game, position_game
from controller.gare import relative_error, solve_gare
from sitl_sim.link import free_tcp_port
from tests.waiting import tcp_listening, wait_until

BIN = Path(sys.executable).parent



def test_a_second_process_watches_the_weights_converge(tmp_path):
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    # the watcher listens first; uav-ctl then finds its default port taken and connects to it (a mesh)
    # (stopped by SIGINT once the flight is over: a wall-time --duration of its own ended it before the
    # position game learned on a loaded machine; 300 s is only a backstop)
    watch = subprocess.Popen([str(BIN / "uav-watch"), "--listen", endpoint, "--json-lines", "--duration", "300"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until(lambda: tcp_listening(zport), f"uav-watch listening on TCP {zport}", procs=(watch,))
    try:
        fly = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-log", "--duration", "30", "--zenoh-listen", endpoint,
                              "--json", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=120)
    finally:
        time.sleep(0.5)  # the last samples on their way
        watch.send_signal(signal.SIGINT)
        out, err = watch.communicate(timeout=60)
    assert fly.returncode == 0, fly.stderr
    msgs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    keys = {m["key"] for m in msgs}
    assert {"uav/1/cost", "uav/1/tracking", "uav/1/status"} <= keys
    for game, g in (("position", position_game(NominalModel())), ("attitude", attitude_game(NominalModel()))):
        w = [m for m in msgs if m["key"] == f"uav/1/learner/{game}/weights" and "K" in m]
        assert w, f"no {game} weights"
        iterations = sorted({m["iteration"] for m in w})
        assert len(iterations) >= 2
        errs = [relative_error(np.array(m["K"]), solve_gare(g).K) for m in w]
        assert errs[-1] < 0.02 and errs[-1] < errs[0]  # converging while the second process watches
        assert all(m["schema"] == "uav.learner.weights/1" for m in w)


def test_the_sitl_publishes_its_status_when_asked(tmp_path):
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    watch = subprocess.Popen([str(BIN / "uav-watch"), "--listen", endpoint, "--json-lines", "--duration", "4"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_until(lambda: tcp_listening(zport), f"uav-watch listening on TCP {zport}", procs=(watch,))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", "127.0.0.1:0", "--remote", f"127.0.0.1:{port}",
                             "--scenario", "hover", "--speed", "2", "--zenoh-connect", endpoint, "--quiet"])
    try:
        out, _ = watch.communicate(timeout=30)
    finally:
        sitl.terminate()
        sitl.wait(timeout=10)
    msgs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    status = [m for m in msgs if m["key"] == "uav/1/sitl/status"]
    assert status and status[-1]["schema"] == "uav.sitl.status/1" and status[-1]["mode"] == "HOLD"
