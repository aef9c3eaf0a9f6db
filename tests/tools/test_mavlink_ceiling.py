"""The ceiling benchmark's ping-pongs work and clean up (their speed is the benchmark's, not a test's)."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading

import pytest

from sitl_sim.link import free_udp_port
from tools import mavlink_ceiling
from tools.mavlink_ceiling import ping_pong


@pytest.mark.parametrize("busy_poll", [False, True])
def test_the_ping_pong_answers_every_step(busy_poll):
    r = ping_pong(50, busy_poll=busy_poll)  # asserts inside that every answer carries the step it answers
    assert r["round_trips"] == 50 and r["wall_s"] > 0 and r["round_trips_per_s"] == 50 / r["wall_s"]
    assert r["wait"] == ("busy-poll" if busy_poll else "sleep")


def test_the_echo_is_started_only_with_its_ports():
    out = subprocess.run([sys.executable, "-m", "tools.mavlink_ceiling"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and "usage" in out.stderr  # not started by hand without its ports
    out = subprocess.run([sys.executable, "-m", "tools.mavlink_ceiling", "echo", "1", "2", "spin"], capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 1 and "usage" in out.stderr


def test_a_busy_polling_echo_gives_up_when_its_partner_is_gone(monkeypatch):
    """A polling echo burns a core while it waits: without a partner it must end, not spin on."""
    monkeypatch.setattr(mavlink_ceiling, "TIMEOUT_S", 0.3)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    try:
        t = threading.Thread(target=mavlink_ceiling.echo, args=(free_udp_port(), peer.getsockname()[1], True),
                             daemon=True)
        t.start()
        peer.settimeout(5.0)
        assert peer.recv(16) == b"ready"
        t.join(timeout=5.0)  # the partner never sends: the echo gives up after TIMEOUT_S
        assert not t.is_alive()
    finally:
        peer.close()
