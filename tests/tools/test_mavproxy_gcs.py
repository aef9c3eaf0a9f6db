"""A ground station on the `--gcs` link sees the ArduPilot personality as it would see ArduCopter: MAVProxy
(headless, stock) connects, lists the parameters at once (MAVFTP is refused, not left to time out),
follows mode changes and arming, and prints none of the false alarms it printed before (a "fence
breach" from SYS_STATUS's geofence bit, which ArduPilot sets in health whenever the fence has not
failed; "Arming checks disabled" for want of ARMING_CHECK; an FTP time-out).

MAVProxy is installed by `make test` without its GUI dependencies (see the Makefile); without it this
test skips and says so. The oracle is MAVProxy's own output.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl_sim.link import free_udp_port
from tools.processes import stop

BIN = Path(sys.executable).parent
MAVPROXY = BIN / "mavproxy.py"
FALSE_ALARMS = ("fence breach", "FTP: request timed out", "Arming checks disabled", "Traceback", "link 1 down")
PARAMS = {"MOT_THST_HOVER", "GUID_OPTIONS", "GUID_TIMEOUT", "MOT_THST_EXPO", "ATC_ANGLE_BOOST", "ARMING_CHECK"}

pytestmark = pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy is not installed in this venv: `make test` "
                                "installs it (pip install --no-deps MAVProxy pyserial)")


class Session:
    """MAVProxy's stdin and stdout, line by line."""

    def __init__(self, cmd: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:  # type: ignore[union-attr]
            self._q.put(line.rstrip("\n"))

    def expect(self, pattern: str, timeout: float = 15.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.lines.append(line)
            if re.search(pattern, line):
                return line
        raise AssertionError(f"MAVProxy never printed {pattern!r}; it printed:\n" + "\n".join(self.lines[-40:]))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")  # type: ignore[union-attr]
        self.proc.stdin.flush()  # type: ignore[union-attr]

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                self.lines.append(self._q.get(timeout=0.1))
            except queue.Empty:
                pass


@contextlib.contextmanager
def mavproxy_on_gcs_link(tmp_path: Path, *firmware: str):
    """``uav-sitl *firmware`` with a ``--gcs`` link and MAVProxy (headless) on it; both stopped after."""
    vport, cport, gport = free_udp_port(), free_udp_port(), free_udp_port()
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), *firmware, "--ready-time", "1", "--scenario", "hover",
                             "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             "--gcs", f"127.0.0.1:{gport}", "--quiet"])
    # MAVProxy says "link 1 down" after `timeout` s (5) of its own wall clock without a message; a starved
    # machine (the suite beside two busy processes) starves MAVProxy too, so its backstop is 60 s here: a
    # vehicle that goes silent is still caught, a busy machine is not
    mp = Session([sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{gport}", "--nowait",
                  "--cmd", "set timeout 60"], tmp_path)
    try:
        yield mp
    finally:
        stop(mp.proc, timeout=5)
        stop(sitl, timeout=5)


def saved_parameters(mp: Session, tmp_path: Path) -> set[str]:
    """The names MAVProxy saved to mav.parm once it had them all (as many as it said it saved)."""
    n = int(re.search(r"Saved (\d+) parameters", mp.expect(r"Saved \d+ parameters to mav.parm", 20.0)).group(1))
    saved = {line.split()[0] for line in (tmp_path / "mav.parm").read_text().splitlines() if line.strip()}
    assert n == len(saved), saved
    return saved


def test_mavproxy_on_the_gcs_link_sees_arducopter_without_false_alarms(tmp_path):
    with mavproxy_on_gcs_link(tmp_path, "--firmware", "ardupilot") as mp:
        mp.expect(r"Detected vehicle 1:1")
        mp.expect(r"Mode STABILIZE")
        saved = saved_parameters(mp, tmp_path)
        assert PARAMS <= saved, saved
        if not any("origin set" in line for line in mp.lines):  # the readiness phase, as STATUSTEXT ("AP: ...")
            mp.expect(r"origin set")
        mp.send("mode GUIDED_NOGPS")
        mp.expect(r"Mode GUIDED_NOGPS")
        mp.send("arm throttle")
        mp.expect(r"^ARMED")
        mp.send("param show GUID_TIMEOUT")
        mp.expect(r"GUID_TIMEOUT\s+3(\.0)?")
        mp.send("disarm")
        mp.expect(r"^DISARMED")
        mp.send("mode LAND")
        mp.expect(r"Mode LAND")
        mp.drain(2.0)  # a SYS_STATUS or two more (MAVProxy asked for the streams at its 4 Hz)
    alarms = [ln for ln in mp.lines if any(a in ln for a in FALSE_ALARMS)]
    assert not alarms, alarms


PX4_PARAMS = {"MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "NAV_DLL_ACT"}


def test_mavproxy_on_the_gcs_link_sees_px4_without_false_alarms(tmp_path):
    """The PX4 personality as stock PX4 (--stock-params): parameters listed at once, the boot mode (HOLD,
    which MAVProxy names LOITER), mode changes and arming followed, no false alarm of ours.

    Three things MAVProxy does with any PX4, the real one included, and are not ours: its `mode NAME` command
    fails on PX4 (pymavlink's px4_map holds tuples that its set_mode sends as one number), so the modes are
    asked with DO_SET_MODE; it prints "fence breach" once, because its fence module starts healthy and PX4's
    SYS_STATUS never sets the geofence bit (its SYS_STATUS stream fills in batteries, motors, sensors, RC,
    estimates, logging and pressure only), as ours does not; and "Arming checks disabled" at arming, because
    it looks for ArduPilot's ARMING_CHECK or ARMING_SKIPCHK, which PX4 does not have."""
    with mavproxy_on_gcs_link(tmp_path, "--firmware", "px4", "--stock-params") as mp:
        mp.expect(r"Detected vehicle 1:1")
        mp.expect(r"Mode LOITER")
        saved = saved_parameters(mp, tmp_path)
        assert PX4_PARAMS <= saved and not any(p.startswith("UAV_") for p in saved), saved
        mp.send("long DO_SET_MODE 1 3 0")  # POSCTL: custom main mode 3
        mp.expect(r"Mode POSCTL")
        mp.send("arm throttle")
        mp.expect(r"^ARMED")
        mp.send("param show COM_OF_LOSS_T")
        mp.expect(r"COM_OF_LOSS_T\s+1(\.0)?")
        mp.send("disarm")
        mp.expect(r"^DISARMED")
        mp.send("long DO_SET_MODE 1 4 6")  # AUTO.LAND
        mp.expect(r"Mode LAND")
        mp.drain(2.0)
    any_px4 = ("fence breach", "Arming checks disabled")  # MAVProxy's with any PX4 (see above): once each
    for text in any_px4:
        assert sum(text in ln for ln in mp.lines) == 1, text
    alarms = [ln for ln in mp.lines if any(a in ln for a in FALSE_ALARMS if a not in any_px4)]
    assert not alarms, alarms
