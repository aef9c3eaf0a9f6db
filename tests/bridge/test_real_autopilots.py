"""uav-ctl against the real autopilots' SITLs, unchanged: opt-in, since neither CI nor a fresh clone
has them. Build them outside this repository and point at them:

    UAV_ARDUPILOT_SITL=/path/to/ardupilot/build/sitl/bin/arducopter
    UAV_ARDUPILOT_DEFAULTS=/path/to/ardupilot/Tools/autotest/default_params/copter.parm

Each SITL runs with its stock defaults inside a private network namespace (``unshare -n``, loopback
up: ArduPilot's SITL binds 0.0.0.0 and nothing may leave 127.0.0.1), uav-ctl beside it in the same
namespace, and both are stopped by their process ids.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
ARDUPILOT = os.environ.get("UAV_ARDUPILOT_SITL")
ARDUPILOT_DEFAULTS = os.environ.get("UAV_ARDUPILOT_DEFAULTS")


def _netns_available() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


def _in_netns(script: str, timeout: float) -> subprocess.CompletedProcess:
    """Run a bash script in a new network namespace with only loopback up."""
    return subprocess.run(["unshare", "-n", "bash", "-c", "ip link set lo up\n" + script], capture_output=True,
                          text=True, timeout=timeout)


requires_ardupilot = pytest.mark.skipif(
    not (ARDUPILOT and ARDUPILOT_DEFAULTS and Path(ARDUPILOT).is_file() and Path(ARDUPILOT_DEFAULTS).is_file()
         and _netns_available()),
    reason="the real ArduCopter SITL is not configured: set UAV_ARDUPILOT_SITL (the arducopter binary) and "
           "UAV_ARDUPILOT_DEFAULTS (Tools/autotest/default_params/copter.parm), and run where unshare -n works")


@requires_ardupilot
def test_uav_ctl_asks_arducopter_for_its_streams_waits_for_it_and_flies(tmp_path):
    out, err, pid = tmp_path / "ctl.json", tmp_path / "ctl.err", tmp_path / "sitl.pid"
    sitl = (f"cd {shlex.quote(str(tmp_path))} && {shlex.quote(ARDUPILOT)} --model quad --speedup 1 "
            f"--defaults {shlex.quote(ARDUPILOT_DEFAULTS)} -w > sitl.out 2>&1 & echo $! > {pid}")
    ctl = (f"{BIN / 'uav-ctl'} --connect tcp:127.0.0.1:5760 --duration 30 --controller r3f2-irl-ff --no-zenoh "
           f"--json {out} 2> {err}")
    script = f"{sitl}\nsleep 1\n{ctl}\necho ctl=$?\nkill $(cat {pid}); wait $(cat {pid}) 2>/dev/null; true"
    res = _in_netns(script, timeout=400)
    text = err.read_text() if err.exists() else ""
    assert "ctl=0" in res.stdout, text[-3000:]
    s = json.loads(out.read_text())
    att, pos = s["streams"]["ATTITUDE"], s["streams"]["LOCAL_POSITION_NED"]
    # asked with SET_MESSAGE_INTERVAL, acknowledged, and delivered at the rate asked for (>= 80 Hz control)
    assert att["set_message_interval"] == "accepted" and pos["set_message_interval"] == "accepted", s["streams"]
    assert att["measured_hz"] >= 80 and pos["measured_hz"] >= 80, s["streams"]
    assert s["dialect"] == "ardupilot" and s["exit_reason"] == "duration reached"
    assert s["ticks"] / s["scenario_s"] >= 80, (s["ticks"], s["scenario_s"])  # control at the rate delivered
    print(json.dumps({k: s[k] for k in ("ticks", "scenario_s", "rms_pos_after_10s", "J1", "J2", "streams")}, indent=1))
