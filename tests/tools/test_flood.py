"""A live flood: a lockstep flight of uav-sitl and uav-ctl while a flooder sends both of them random
bytes, mutated frames and valid frames with NaN fields, from a foreign system id and spoofing the
real ones (the companion's 245/191 to the vehicle, the vehicle's 1/1 to the companion).

The flight must complete (exit 0, no failsafe, no resumed offboard), fly exactly as the clean one
(J̄₁, J̄₂ and the tick count equal to the last digit: lockstep is deterministic, and garbage never
steps the lockstep vehicle), and both processes' summaries must show the garbage counted: bytes
skipped, bad CRCs, NaN fields rejected, foreign senders refused. (The spoofed NaN commands are
refused with ACKs addressed to 245/191, so the companion also sees refusals it did not cause while
asking for offboard control and arming: a refusal followed by the acceptance of its own command is
not taken as its answer.)
"""

from __future__ import annotations

import json
import math
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as m2

from sitl_sim.link import free_udp_port
from tools.processes import stop

BIN = Path(sys.executable).parent
DURATION = 20.0  # [s] of scenario time
NAN = math.nan


def _codec(sysid: int, compid: int) -> m2.MAVLink:
    return m2.MAVLink(None, sysid, compid)


def _nan_frames_to_vehicle(rng: random.Random, mav: m2.MAVLink) -> list[bytes]:
    """Valid frames (correct CRC) that the vehicle must reject for their NaN fields."""
    stamp = rng.randrange(1 << 32)
    msgs = [
        m2.MAVLink_set_attitude_target_message(stamp, 1, 1, 0, [NAN, 0, 0, 0], 0, 0, 0, NAN),
        m2.MAVLink_set_attitude_target_message(stamp, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, math.inf),
        m2.MAVLink_set_actuator_control_target_message(stamp * 1000, 0, 1, 1, [NAN, 0, 0, 0.5, 0, 0, 0, 0]),
        m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, NAN, NAN, 0, 0, 0, 0, 0),
        m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, NAN, NAN, NAN, 0, 0, 0, 0),
        m2.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", NAN, m2.MAV_PARAM_TYPE_REAL32),
        m2.MAVLink_param_set_message(1, 1, b"MPC_LAND_SPEED", -math.inf, m2.MAV_PARAM_TYPE_REAL32),
    ]
    out = []
    for msg in msgs:
        out.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    return out


def _nan_frames_to_companion(rng: random.Random, mav: m2.MAVLink) -> list[bytes]:
    """Valid frames that the companion must never use (NaN telemetry and parameters)."""
    stamp = rng.randrange(1 << 32)
    msgs = [
        m2.MAVLink_attitude_message(stamp, NAN, 0, 0, 0, 0, 0),
        m2.MAVLink_local_position_ned_message(stamp, NAN, NAN, NAN, 0, 0, 0),
        m2.MAVLink_param_value_message(b"MPC_THR_HOVER", NAN, m2.MAV_PARAM_TYPE_REAL32, 12, 0),
    ]
    out = []
    for msg in msgs:
        out.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    return out


def _mutate(rng: random.Random, frame: bytes) -> bytes:
    """A bit flip, a truncation, an inserted byte or a wrong CRC (only ever of frames whose fields
    are NaN, so that even a CRC collision carries nothing that could be applied)."""
    b = bytearray(frame)
    kind = rng.randrange(4)
    if kind == 0:
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == 1:
        del b[rng.randrange(1, len(b)):]
    elif kind == 2:
        b.insert(rng.randrange(1, len(b)), rng.randrange(256))
    else:
        b[-1] ^= 0xFF
    return bytes(b)


def _pool(rng: random.Random, make: Callable[[random.Random, m2.MAVLink], list[bytes]], codecs: list[m2.MAVLink],
          n: int) -> list[bytes]:
    """n datagrams: random bytes, mutated frames, valid NaN frames (one to three per datagram)."""
    out = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            out.append(rng.randbytes(rng.randrange(1, 280)))
            continue
        frames = make(rng, codecs[rng.randrange(len(codecs))])
        pick = [frames[rng.randrange(len(frames))] for _ in range(rng.randrange(1, 4))]
        out.append(b"".join(_mutate(rng, f) for f in pick) if kind == 1 else b"".join(pick))
    return out


class Flooder(threading.Thread):
    """Sends ``rate`` datagrams/s to each of the two ports from its own socket (127.0.0.1 only)."""

    def __init__(self, vport: int, cport: int, rate: float = 1500.0, seed: int = 7) -> None:
        super().__init__(daemon=True)
        rng = random.Random(seed)
        to_vehicle = [_codec(77, 1), _codec(245, 191)]  # a foreign system, and the companion's ids spoofed
        to_companion = [_codec(9, 1), _codec(1, 1)]  # a foreign system, and the vehicle's ids spoofed
        self.pools = {vport: _pool(rng, _nan_frames_to_vehicle, to_vehicle, 3000),
                      cport: _pool(rng, _nan_frames_to_companion, to_companion, 3000)}
        self.sent = {vport: 0, cport: 0}
        self.rate = rate
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self._halt = threading.Event()

    def run(self) -> None:
        period = 0.01
        burst = max(1, int(self.rate * period))
        i = 0
        next_t = time.monotonic()
        while not self._halt.is_set():
            for port, pool in self.pools.items():
                for k in range(burst):
                    try:
                        self.sock.sendto(pool[(i + k) % len(pool)], ("127.0.0.1", port))
                        self.sent[port] += 1
                    except OSError:  # nobody bound there yet (ICMP port unreachable), or a full buffer
                        pass
            i += burst
            next_t += period
            self._halt.wait(max(0.0, next_t - time.monotonic()))

    def stop(self) -> None:
        self._halt.set()
        self.join(5.0)
        self.sock.close()


def _flight(tmp_path: Path, name: str, flood: bool) -> tuple[dict, dict, dict]:
    """One lockstep flight; returns (uav-ctl summary, uav-sitl summary, datagrams flooded per side)."""
    vport, cport = free_udp_port(), free_udp_port()
    ctl_json, sitl_json = tmp_path / f"{name}_ctl.json", tmp_path / f"{name}_sitl.json"
    procs: list[subprocess.Popen] = []
    flooder = None
    try:
        procs.append(subprocess.Popen(
            # a lockstep timeout of 2 s, not 0.5: on a loaded machine a process can stall for over 0.5 s (0.6 s
            # measured), the vehicle would then free-run steps and no flight would equal another
            [str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}", "--lockstep",
             "--lockstep-timeout", "2", "--duration", f"{DURATION + 10:g}", "--allow-sysid", "245",
             "--allow-compid", "191", "--summary-json", str(sitl_json), "--quiet"]))
        if flood:
            flooder = Flooder(vport, cport)
            flooder.start()
        procs.append(subprocess.Popen(
            [str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", f"{DURATION:g}",
             "--controller", "gare-hinf", "--quiet", "--no-zenoh", "--json", str(ctl_json)],
            stderr=subprocess.PIPE, text=True))
        _, err = procs[1].communicate(timeout=60)
        assert procs[1].returncode == 0, err
        if flooder is not None:
            flooder.stop()
        procs[0].send_signal(signal.SIGTERM)
        procs[0].wait(timeout=10)
    finally:
        if flooder is not None and flooder.is_alive():
            flooder.stop()
        stop(*procs, timeout=5)
    flooded = {"vehicle": flooder.sent[vport], "companion": flooder.sent[cport]} if flooder else {}
    return json.loads(ctl_json.read_text()), json.loads(sitl_json.read_text()), flooded


def test_a_flooded_lockstep_flight_flies_as_the_clean_one_and_counts_the_garbage(tmp_path):
    clean, clean_sitl, _ = _flight(tmp_path, "clean", flood=False)
    t0 = time.monotonic()
    ctl, sitl, flooded = _flight(tmp_path, "flood", flood=True)
    wall = time.monotonic() - t0
    # the flight: completed, no failsafe, the clean one's
    assert ctl["exit_reason"] == "duration reached" and ctl["scenario_s"] >= DURATION - 0.05
    assert sitl["failsafes"] == 0 and clean_sitl["failsafes"] == 0
    assert ctl["ticks"] == clean["ticks"]
    assert ctl["resumed"] == 0 and clean["resumed"] == 0  # offboard control was never lost and asked for again
    # the flood arrived (1500 datagrams/s at each port for as long as the flight took: about a second
    # or two of wall time in lockstep, so the count depends on the machine's speed) ...
    assert flooded["vehicle"] > 500 and flooded["companion"] > 500, flooded
    v, c = sitl["links"]["offboard"], ctl["link"]
    assert v["datagrams"] - clean_sitl["links"]["offboard"]["datagrams"] >= 0.5 * flooded["vehicle"]
    assert c["datagrams"] - clean["link"]["datagrams"] >= 0.5 * flooded["companion"]
    # ... and was counted by the vehicle: garbage skipped, bad CRCs, NaN fields rejected, the
    # foreign system refused (only 245/191 may command it)
    assert v["garbage_bytes"] > 0 and v["bad_crc"] > 0 and v["rejected_fields"] > 0 and v["disallowed_sender"] > 0
    assert clean_sitl["links"]["offboard"]["rejected_fields"] == 0
    # ... and by the companion: garbage skipped, bad CRCs, every valid frame from the flooder foreign
    assert c["garbage_bytes"] > 0 and c["bad_crc"] > 0 and c["foreign"] + c["unlocked"] > 0
    assert ctl["telemetry_dropped"] == 0  # no flooded NaN sample reached the handlers
    print(f"flood: {flooded}, flooded flight {wall:.1f} s wall, J1 {ctl['J1']:.3f} vs clean {clean['J1']:.3f}; "
          f"vehicle {v}; companion {c}")
    # lockstep flights are deterministic to the last digit (two clean ones agree exactly), so a flooded
    # flight in which nothing was applied is the clean flight: J1 and J2 equal, not close (garbage stamped
    # ahead never steps the lockstep vehicle; one garbage-stepped tick moved J1 by 6e-11). Until
    # 2026-12-21 about one run in six differed (J1 51.912 vs 51.226): the vehicle's refusal of a spoofed
    # NaN arm command, addressed to the companion's ids, came just before the acceptance of the
    # companion's own arm and was taken as its answer (it flew neutral setpoints until the heartbeat
    # said armed). A refusal now waits out CompanionConfig.ack_grace (0.1 s) for a contradicting acceptance.
    assert (ctl["J1"], ctl["J2"]) == (clean["J1"], clean["J2"]), (ctl["refusals_contradicted"], ctl["arm_refusals"])
    assert ctl["arm_refusals"] == 0
