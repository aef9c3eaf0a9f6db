"""End to end: `uav-sitl` as its own process, driven by a plain pymavlink client (tests/mavclient.py).

The client does what a companion computer does with PX4: heartbeat, parameters (an INT32 one set as PX4
takes it, its bytes in the float), LOCAL_POSITION_NED asked at 100 Hz (PX4 sends 30 Hz unasked),
setpoint stream, OFFBOARD, arm, hover, and then it goes silent and watches the failsafe land it.
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m2

from tests.mavclient import Client, free_port

UAV_SITL = Path(sys.executable).parent / "uav-sitl"
OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)
POSCTL = 3 << 16
LAND = (4 << 16) | (6 << 24)


def bytewise(value: int) -> float:
    """An INT32 parameter's value as PX4 carries it in the float field (its bytes)."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


@pytest.fixture
def sitl(tmp_path):
    """Start uav-sitl (rigid model, hover scenario, lockstep) on free ports; always clean up."""
    procs = []

    def start(*extra: str):
        vport, cport = free_port(), free_port()
        summary = tmp_path / f"summary{len(procs)}.json"
        cmd = [
            str(UAV_SITL), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
            "--summary-json", str(summary), "--quiet", *extra,
        ]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        client = Client(cport, vport)
        return proc, client, summary

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        if proc.stdout:
            proc.stdout.close()
        if proc.stderr:
            proc.stderr.close()


def _params(client: Client) -> dict[str, float]:
    client.send(m2.MAVLink_param_request_list_message(1, 1))
    values: dict[str, float] = {}
    count = None
    for _ in range(100):
        for msg in client.recv(0.05):
            if msg.get_type() == "PARAM_VALUE":
                values[msg.param_id] = msg.param_value
                count = msg.param_count
        if count is not None and len(values) >= count:
            break
    return values


def test_plain_client_hovers_then_sees_failsafe_and_landing(sitl):
    proc, c, summary_path = sitl("--model", "rigid", "--scenario", "hover", "--lockstep")
    try:
        hb = c.wait_for("HEARTBEAT", timeout=20)  # first start compiles nothing but imports numba
        assert hb.type == m2.MAV_TYPE_QUADROTOR and hb.autopilot == m2.MAV_AUTOPILOT_PX4
        assert not hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED

        params = _params(c)
        assert 0.45 < params["MPC_THR_HOVER"] < 0.55
        assert params["COM_OF_LOSS_T"] == pytest.approx(1.0)
        assert params["UAV_MASS"] == pytest.approx(2.33)
        hover = params["MPC_THR_HOVER"]
        assert params["COM_OBL_RC_ACT"] == 0.0  # PX4's default: position mode (held: no sticks)
        # land when offboard is lost (COM_OBL_RC_ACT 4, INT32: bytewise), shorten the landed-disarm delay
        for name, value, ptype in (("COM_OBL_RC_ACT", bytewise(4), m2.MAV_PARAM_TYPE_INT32),
                                   ("COM_DISARM_LAND", 0.5, m2.MAV_PARAM_TYPE_REAL32)):
            c.send(m2.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
            echo = c.wait_for("PARAM_VALUE", pred=lambda m, n=name: m.param_id == n)
            assert echo.param_type == ptype and struct.pack("<f", echo.param_value) == struct.pack("<f", value)
        c.command(m2.MAV_CMD_SET_MESSAGE_INTERVAL, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10000)
        assert c.ack(m2.MAV_CMD_SET_MESSAGE_INTERVAL) == m2.MAV_RESULT_ACCEPTED

        phase, t0, t_hover, last_sp = "stream", None, None, None
        acks: dict[str, int] = {}
        hover_z: list[float] = []
        answered = -1
        sent = set()
        for _ in range(20000):
            for msg in c.recv(0.05):
                kind = msg.get_type()
                if kind == "COMMAND_ACK":
                    acks.setdefault(f"{msg.command}:{len(acks)}", msg.result)
                if kind != "LOCAL_POSITION_NED" or msg.time_boot_ms == answered:
                    continue
                answered = msg.time_boot_ms
                t = msg.time_boot_ms / 1000.0
                z, vz = -msg.z, -msg.vz
                t0 = t if t0 is None else t0
                target = 2.0 if phase != "stream" else 0.0
                thrust = 0.0 if phase == "stream" else min(max(hover * (1 + (1.5 * (target - z) - 2.0 * vz) / 9.8), 0), 1)
                c.attitude(msg.time_boot_ms, thrust)
                last_sp = t
                if t - t0 >= 0.4 and "early" not in sent:
                    sent.add("early")  # disarmed: taken at once (PX4 wants the stream for arming)
                    c.command(m2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
                if t - t0 >= 1.2 and "mode" not in sent:
                    sent.add("mode")
                    c.command(m2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
                if t - t0 >= 1.4 and "arm" not in sent:
                    sent.add("arm")
                    c.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                if phase == "stream" and "arm" in sent and c.last["HEARTBEAT"].base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED:
                    phase = "climb"
                elif phase == "climb" and abs(z - 2.0) < 0.02 and abs(vz) < 0.02:
                    phase, t_hover = "hover", t
                elif phase == "hover":
                    hover_z.append(z)
                    if t - t_hover >= 10.0:
                        phase = "done"
            if phase == "done":
                break
        assert phase == "done", f"flight stuck in phase {phase}"
        results = list(acks.values())
        assert results[:3] == [m2.MAV_RESULT_ACCEPTED, m2.MAV_RESULT_ACCEPTED, m2.MAV_RESULT_ACCEPTED]
        assert max(abs(z - 2.0) for z in hover_z) < 0.05, "hover at constant altitude for 10 s"
        assert c.last["HEARTBEAT"].custom_mode == OFFBOARD

        # go silent: the vehicle must fail safe 1.0-1.2 s later (simulated time), land, disarm
        failsafe_t = landed_t = disarmed_t = None
        modes = []
        for _ in range(2000):
            for msg in c.recv(0.05):
                if msg.get_type() == "STATUSTEXT" and "Failsafe: offboard lost" in msg.text and failsafe_t is None:
                    failsafe_t = c.t_ms / 1000.0
                if msg.get_type() == "HEARTBEAT":
                    modes.append(msg.custom_mode)
                    if failsafe_t and not msg.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED:
                        disarmed_t = c.t_ms / 1000.0
                if msg.get_type() == "EXTENDED_SYS_STATE" and msg.landed_state == m2.MAV_LANDED_STATE_ON_GROUND:
                    landed_t = landed_t or (c.t_ms / 1000.0 if failsafe_t else None)
            if disarmed_t:
                break
        assert failsafe_t is not None, "no failsafe STATUSTEXT"
        assert 1.0 <= failsafe_t - last_sp <= 1.2
        assert LAND in modes and HOLD not in modes and POSCTL not in modes
        assert landed_t is not None and disarmed_t is not None
        assert -c.last["LOCAL_POSITION_NED"].z == pytest.approx(0.0, abs=1e-9)
    finally:
        c.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    summary = json.loads(summary_path.read_text())
    assert summary["failsafes"] == 1
    assert summary["touchdown_speed_max"] < 1.0
    assert summary["links"]["offboard"]["rejected_fields"] == 0


def test_bad_options_give_one_clear_line(tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text("[body]\nmass = -1\n")
    for args, needle in (
        (["--vehicle", str(bad)], "mass"),
        (["--vehicle", str(tmp_path / "missing.toml")], "cannot read"),
        (["--remote", "nowhere"], "--remote"),
        (["--sysid", "0"], "--sysid"),
    ):
        out = subprocess.run([str(UAV_SITL), "--local", "127.0.0.1:0", *args], capture_output=True, text=True, timeout=30)
        assert out.returncode == 2
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("uav-sitl: error:") and needle in lines[0]


def test_port_in_use_is_a_clear_error():
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        out = subprocess.run([str(UAV_SITL), "--local", f"127.0.0.1:{port}"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2
    assert "cannot bind" in out.stderr and "--local" in out.stderr


def test_print_vehicle_gives_a_file_the_sitl_accepts(tmp_path):
    out = subprocess.run([str(UAV_SITL), "--print-vehicle"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0 and "[body]" in out.stdout
    mine = tmp_path / "mine.toml"
    mine.write_text(out.stdout.replace("mass = 2.33", "mass = 2.0"))
    bad_port = subprocess.run(  # the file loads; only the (bad) disturbance file stops it
        [str(UAV_SITL), "--local", "127.0.0.1:0", "--vehicle", str(mine), "--disturbance", str(tmp_path / "no.csv")],
        capture_output=True, text=True, timeout=30,
    )
    assert bad_port.returncode == 2 and "no.csv" in bad_port.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_lockstep_vehicle_waiting_for_a_setpoint_stops_at_once_on_a_signal(sitl, sig):
    # the vehicle streams, then waits up to --lockstep-timeout (here 60 s) for the setpoint of its step;
    # a signal must end that wait, not be held until the time-out (Python resumes select() after a
    # signal handler: without the vehicle's wake-up socket this took the whole 60 s)
    proc, c, summary_path = sitl("--lockstep", "--lockstep-timeout", "60", "--scenario", "hover")
    try:
        c.wait_for("ATTITUDE", timeout=30.0)
        time.sleep(0.5)  # nothing answers: it is waiting for the step's setpoint
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0  # well inside the 60 s it would otherwise wait
    finally:
        c.close()
    assert json.loads(summary_path.read_text())["steps"] >= 0
