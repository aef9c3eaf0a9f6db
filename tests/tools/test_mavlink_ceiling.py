"""The ceiling benchmark's ping-pong works and cleans up (its speed is the benchmark's, not a test's)."""

from __future__ import annotations

import subprocess
import sys

from tools.mavlink_ceiling import ping_pong


def test_the_ping_pong_answers_every_step():
    r = ping_pong(50)  # asserts inside that every answer carries the step it answers
    assert r["round_trips"] == 50 and r["wall_s"] > 0 and r["round_trips_per_s"] == 50 / r["wall_s"]
    out = subprocess.run([sys.executable, "-m", "tools.mavlink_ceiling"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and "usage" in out.stderr  # not started by hand without its ports
