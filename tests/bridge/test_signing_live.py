"""Intruders: with MAVLink 2 signing on both sides, unsigned, wrongly signed and replayed frames are
refused and counted by both processes and the signed flight flies as the clean one does; without
signing, only the configured system/component ids command the vehicle. Logs keep no signatures."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as m2

from bridge.framing import make_mav
from sitl_sim.link import free_udp_port
from tests.waiting import udp_bound, wait_until
from tools.intruder import Intruder

BIN = Path(sys.executable).parent



def _flight(tmp_path: Path, name: str, key: Path | None = None, intruder_codecs=None, proxy: list[str] | None = None,
            sitl_extra: list[str] | None = None, log: bool = False,
            attack_companion: bool = True) -> tuple[dict, dict, dict | None]:  # noqa: ANN001
    vport, cport = free_udp_port(), free_udp_port()
    remote, procs = cport, []
    signing = ["--signing-key", str(key)] if key else []
    pjson = tmp_path / f"{name}_proxy.json"
    if proxy:
        up, down = free_udp_port(), free_udp_port()
        procs.append(subprocess.Popen([str(BIN / "uav-faultproxy"), "--up", str(up), "--down", str(down), "--vehicle",
                                       str(vport), "--companion", str(cport), "--seed", "9", "--json", str(pjson),
                                       *proxy], stderr=subprocess.DEVNULL))
        remote = up
    sjson, cjson = tmp_path / f"{name}_sitl.json", tmp_path / f"{name}_ctl.json"
    # a lockstep timeout of 2 s, not 0.5: on a loaded machine a process can stall for over 0.5 s (0.6 s
    # measured), the vehicle would then free-run steps and the flight would no longer equal the clean one
    procs.append(subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{remote}",
                                   "--lockstep", "--lockstep-timeout", "2", "--quiet", "--summary-json", str(sjson),
                                   *signing, *(sitl_extra or [])]))
    # one intruding datagram every 2 ms of wall time, from when the vehicle has its port: the counts below
    # depend on how fast the lockstep flight runs (a 12-s flight flies in under 0.3 s at 7 000 ticks/s)
    intruder = Intruder(vport, cport if attack_companion else None, intruder_codecs, period=0.002) \
        if intruder_codecs else None
    try:
        if intruder:
            wait_until(lambda: udp_bound(vport), f"a process bound UDP port {vport}", timeout=60.0)
            intruder.start()
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "12",
                              "--controller", "gare-hinf", "--quiet", "--no-zenoh", "--json", str(cjson), *signing,
                              *(["--log", str(tmp_path / f"{name}.mcap")] if log else [])],
                             capture_output=True, text=True, timeout=120)
    finally:
        try:
            if intruder:
                intruder.close()
        finally:
            for p in reversed(procs):
                p.send_signal(signal.SIGTERM)
                p.wait(timeout=10)
    assert res.returncode == 0, res.stderr
    sitl = json.loads(sjson.read_text())
    sitl["intruder_datagrams"] = intruder.sent if intruder else 0  # what was thrown at it (a wall-clock rate)
    return json.loads(cjson.read_text()), sitl, json.loads(pjson.read_text()) if proxy else None


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    d = _flight(tmp_path_factory.mktemp("clean"), "clean")[0]
    assert d["exit_reason"] == "duration reached" and d["resumed"] == 0
    return d


def _flown(d: dict) -> tuple:
    """What must equal the clean flight's to the last digit (two clean lockstep flights do)."""
    return d["J1"], d["J2"], d["ticks"]


def test_signed_flight_refuses_unsigned_wrongly_signed_and_replayed_frames(tmp_path, clean):
    key = tmp_path / "key.bin"
    key.write_bytes(os.urandom(32))
    wrong = os.urandom(32)
    codecs = [(make_mav(245, 191), make_mav(1, 1)),  # unsigned
              (make_mav(245, 191, wrong), make_mav(1, 1, wrong))]  # signed with another key
    ctl, sitl, proxy = _flight(tmp_path, "signed", key, codecs, ["--both-replay", "0.05", "--both-duplicate", "0.05"],
                               log=True)
    # the signed flight is the clean one: nothing hostile was applied (lockstep is deterministic to the
    # last digit, so any applied frame, replay or duplicate would change J1, J2 or the tick count)
    assert ctl["exit_reason"] == "duration reached"
    assert _flown(ctl) == _flown(clean)
    assert sitl["failsafes"] == 0 and sitl["armed"] and ctl["resumed"] == 0
    assert proxy["up"]["replayed"] > 10 and proxy["down"]["replayed"] > 10
    for st in (ctl["link"], sitl["links"]["offboard"]):
        assert st["unsigned"] > 100 and st["replayed"] > 10
        assert st["bad_signature"] - st["unsigned"] - st["replayed"] > 100  # the wrong key
    # the log keeps no signature and no key: every raw frame is unsigned, and none is SETUP_SIGNING
    with open(tmp_path / "signed.mcap", "rb") as fh:
        raw = [m.data for _, ch, m in make_reader(fh).iter_messages() if ch.topic.startswith("/mavlink/raw/")]
    assert len(raw) > 1000
    assert all(r[0] == 0xFD and not r[2] & 0x01 for r in raw)
    assert key.read_bytes() not in (tmp_path / "signed.mcap").read_bytes()
    rx = m2.MAVLink(None)
    assert all(rx.decode(bytearray(r)) is not None for r in raw[:200])  # CRCs recomputed: still valid frames


def test_only_the_configured_ids_command_the_vehicle(tmp_path, clean):
    # (unsigned, so only the vehicle is attacked: an unsigned impostor heard before the vehicle would
    # be taken for it by any companion; authenticating the vehicle is what signing is for, above)
    codecs = [(make_mav(7, 191), make_mav(1, 1)),  # another system
              (make_mav(245, 1), make_mav(1, 1))]  # our system, another component
    ctl, sitl, _ = _flight(tmp_path, "ids", None, codecs, None, ["--allow-sysid", "245", "--allow-compid", "191"],
                           attack_companion=False)
    assert ctl["exit_reason"] == "duration reached"
    assert _flown(ctl) == _flown(clean)  # exactly the clean flight (lockstep)
    assert sitl["failsafes"] == 0 and sitl["armed"] and ctl["resumed"] == 0
    # every intruding datagram (3 frames, 2-ms wall period: how many depends on the flight's speed) counted
    # as a disallowed sender; a few may land after the vehicle stopped
    assert sitl["intruder_datagrams"] > 50
    assert sitl["links"]["offboard"]["disallowed_sender"] > 2 * sitl["intruder_datagrams"]
