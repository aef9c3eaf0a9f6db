"""Stopping the processes a program or test started: each by its own id, politely first."""

from __future__ import annotations

import subprocess


def stop(*procs: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGTERM each process still running, wait up to ``timeout`` s for it, then SIGKILL it."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
