"""`uav-ctl` flown against a `uav-sitl` process: the pair the companion tests start, each by its own id."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from sitl_sim.link import free_udp_port
from tools.processes import stop

BIN = Path(sys.executable).parent


def udp_link() -> tuple[list[str], str]:
    """Free loopback ports: uav-sitl's ``--local``/``--remote`` arguments and uav-ctl's ``--connect``."""
    vport, cport = free_udp_port(), free_udp_port()
    return ["--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}"], f"udpin:127.0.0.1:{cport}"


def fly_against_sitl(sitl_args: list[str], ctl_args: list[str], timeout: float = 180.0,
                     listen_first: float = 0.0, exit_code: int = 0) -> subprocess.CompletedProcess:
    """Start ``uav-sitl *sitl_args``, run ``uav-ctl *ctl_args`` to its end (it must exit with ``exit_code``),
    then end the vehicle with SIGTERM so that it writes its summary; the vehicle is stopped whatever
    happens. ``listen_first`` [s]: wait before the companion starts (a TCP server must listen first)."""
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), *sitl_args])
    try:
        time.sleep(listen_first)
        ctl = subprocess.run([str(BIN / "uav-ctl"), *ctl_args], capture_output=True, text=True, timeout=timeout)
        assert ctl.returncode == exit_code, ctl.stderr[-3000:]
        sitl.send_signal(signal.SIGTERM)
        sitl.wait(timeout=10)
    finally:
        stop(sitl, timeout=5)
    return ctl
