"""Waiting for a condition, never for wall time: a test's outcome must not depend on how busy the machine is.

``wait_until`` polls a condition with a generous backstop that fails with a message saying what did not
happen (and fails at once if a process the condition needs has exited). The conditions tests wait for
most — a process listening on a loopback port — are read from /proc/net, so no probe can take the port.
Imports nothing of ours.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path

BACKSTOP = 120.0  # [s] a condition not met by then is a failure, not a slow machine


def wait_until(condition: Callable[[], object], what: str, timeout: float = BACKSTOP,
               procs: tuple[subprocess.Popen, ...] = (), every: float = 0.02) -> object:
    """Poll ``condition`` until it returns something truthy (returned); fail after ``timeout`` [s] with
    ``what`` (the condition, as a sentence), or as soon as one of ``procs`` has exited."""
    end = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{' '.join(map(str, p.args))[:120]} exited ({p.returncode}) before {what}")
        if time.monotonic() > end:
            raise AssertionError(f"not within {timeout:g} s: {what}")
        time.sleep(every)


def _bound(table: str, port: int, state: str | None) -> bool:
    want = f":{port:04X}"
    for name in (table, table + "6"):
        path = Path("/proc/net") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            if f[1].endswith(want) and (state is None or f[3] == state):
                return True
    return False


def udp_bound(port: int) -> bool:
    """Whether a process has bound UDP ``port`` (any local address)."""
    return _bound("udp", port, None)


def tcp_listening(port: int) -> bool:
    """Whether a process listens on TCP ``port`` (any local address; state LISTEN)."""
    return _bound("tcp", port, "0A")
