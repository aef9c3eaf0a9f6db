"""The companion over MAVLink: uav-sitl and uav-ctl as two processes (uav-fly), lockstep."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m2

from bridge.link import UdpLink
from controller.factory import make_controller
from controller.games import NominalModel
from sitl_sim.vehicle import load_vehicle
from tests.oracles import gare, matrices, relative_error
from tools.harness import fly

BIN = Path(sys.executable).parent


def _fly(tmp_path, *args: str, timeout: float = 180.0) -> dict:
    out = tmp_path / "fly.json"
    res = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--json", str(out), *args], capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads(out.read_text())


def test_lockstep_flight_over_mavlink_equals_the_in_process_harness_and_learns(tmp_path):
    d = _fly(tmp_path, "--duration", "30")  # the default learner: model-free
    v = load_vehicle()
    ctrl = make_controller("r3f2-irl", NominalModel.from_vehicle(v), thrust_max=v.thrust_max,
                           torque_max=tuple(v.torque_max), v_estimate="model-free")
    # uav-ctl flies t = 0 ... 30.00 s inclusive (3001 ticks), so the harness flies one period more; both
    # normalise thrust and torque by the float32 maxima the vehicle's parameters carry: the same flight,
    # J summed in another order (uav-ctl a running sum, the harness numpy's pairwise sum): 1 ulp measured
    ref = fly(ctrl, duration=30.0 + 0.01, vehicle=v).metrics
    assert d["ticks"] == 3001 and d["telemetry_dropped"] == 0 and d["link"]["bad_crc"] == 0
    assert d["position"]["v_estimate"] == d["attitude"]["v_estimate"] == "model-free"
    assert d["sitl"]["flying_free_steps"] == 0  # armed, the vehicle waited for every tick (uav-fly gave it uav-ctl's pid)
    assert d["J1"] == pytest.approx(ref.J1, rel=1e-13) and d["J2"] == pytest.approx(ref.J2, rel=1e-13)
    for game in ("position", "attitude"):
        g = d[game]
        assert g["status"] == "learned" and g["iterations"] <= 10
        # the learned P and K against the GARE of the plant flown (the nominal plant: nominal = flown),
        # solved here (tests/oracles.py); the error the tool reports must be that error
        P, K, _ = gare(*matrices(v.body, game))
        err = {"P": relative_error(g["P"], P), "K": relative_error(g["K"], K)}
        assert err["P"] < 0.02 and err["K"] < 0.02, err
        assert g["error_vs_nominal"]["P"] == pytest.approx(err["P"], abs=1e-9)
        assert g["error_vs_nominal"]["K"] == pytest.approx(err["K"], abs=1e-9)
    # through the first disturbance window (18.75-25 s), validated a second after it
    assert 25.0 < d["switched_at_s"][0] < 30.0 and 25.0 < d["switched_at_s"][1] < 30.0
    assert d["torque_path"] and d["dialect"] == "uav-sitl"


def test_rigid_body_model_flies_the_figure_eight(tmp_path):
    d = _fly(tmp_path, "--model", "rigid", "--duration", "30", "--learner", "paper")  # learns within 30 s
    assert d["rms_pos_after_10s"] < 1.2 and d["max_pos_after_10s"] < 2.5
    assert d["position"]["status"] == "learned"


def test_against_an_attitude_only_autopilot_the_position_game_flies(tmp_path):
    d = _fly(tmp_path, "--attitude-loop", "autopilot", "--duration", "30")
    assert not d["torque_path"]
    assert d["rms_pos_after_10s"] < 1.2 and d["max_pos_after_10s"] < 2.5
    assert d["position"]["status"] == "learned" and d["attitude"]["status"] == "disabled"


def test_no_vehicle_is_one_clear_error(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "1",
                          "--quiet", "--no-zenoh"], capture_output=True, text=True, timeout=30)
    assert res.returncode == 1
    assert "no autopilot heartbeat within 1 s" in res.stderr


def test_the_link_follows_only_the_vehicle_it_locked_onto():
    link = UdpLink(("127.0.0.1", 0), None, 245, 191)
    port = link.sock.getsockname()[1]
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        vehicle, intruder = socks
        mav_v, mav_i = m2.MAVLink(None, 1, 1), m2.MAVLink(None, 1, 1)  # the intruder even spoofs sysid 1
        hb = m2.MAVLink_heartbeat_message(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
        vehicle.sendto(hb.pack(mav_v), ("127.0.0.1", port))
        assert any(m.get_type() == "HEARTBEAT" for m in link.recv(1.0))
        assert link.vehicle.address == vehicle.getsockname()
        intruder.sendto(b"\xfd\x09garbage" + hb.pack(mav_i), ("127.0.0.1", port))
        intruder.sendto(hb.pack(mav_i), ("127.0.0.1", port))
        assert link.recv(0.5) == []
        assert link.stats.foreign == 2 and link.stats.garbage_bytes > 0
        # from the vehicle's own address, another system's frame (a bridge forwarding it) is foreign too
        vehicle.sendto(hb.pack(m2.MAVLink(None, 7, 1)) + hb.pack(mav_v), ("127.0.0.1", port))
        assert [m.get_srcSystem() for m in link.recv(1.0)] == [1] and link.stats.foreign == 3
        link.send(m2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
        vehicle.settimeout(1.0)
        data, src = vehicle.recvfrom(1000)
        assert src[1] == port and m2.MAVLink(None).parse_buffer(data)[0].get_type() == "SET_ATTITUDE_TARGET"
        intruder.settimeout(0.2)
        with pytest.raises(socket.timeout):
            intruder.recvfrom(1000)
    finally:
        link.close()
        for s in socks:
            s.close()


@pytest.mark.parametrize("key", [None, bytes(range(32))], ids=["unsigned", "signed"])
def test_send_fields_sends_and_taps_what_send_of_the_messages_would(key):
    """The companion's setpoints go out through send_fields (no messages made on an unsigned link): the
    datagram and the frames a log's tap gets are those of send() of the same messages, sequence numbers
    (and signatures) included."""
    items = [(m2.MAVLink_set_actuator_control_target_message, (123_000, 0, 1, 1, [0.25, -1.0, 1e-3, 0.5, 0, 0, 0, 0])),
             (m2.MAVLink_set_attitude_target_message, (123, 1, 1, 7, [0.9, 0.1, -0.3, 0.2], 0.0, 0.0, 0.0, 0.5))]
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    datagrams, taps = [], []
    try:
        for how in ("send", "send_fields"):
            link = UdpLink(("127.0.0.1", 0), rx.getsockname(), 245, 191, signing_key=key)
            if key is not None:
                link.mav.signing.timestamp = 1  # both links sign at the same clock
                link.mav.signing.sign_outgoing = True
            tapped = []
            link.tap = tapped.extend
            try:
                if how == "send":
                    link.send(*[cls(*fields) for cls, fields in items])
                else:
                    link.send_fields(items)
                link.flush_taps()
                datagrams.append(rx.recvfrom(1000)[0])
                taps.append([raw for _, _, raw, _ in tapped])
                assert link.stats.frames_sent == 2 and link.mav.seq == 2
            finally:
                link.close()
    finally:
        rx.close()
    assert b"".join(taps[1]) == datagrams[1] and b"".join(taps[0]) == datagrams[0]
    if key is None:
        assert datagrams[1] == datagrams[0]
    else:  # signed at the wall clock's timestamp: the same frames under their signatures, each one valid
        from bridge.framing import FrameStats, loggable_frame, make_mav, parse_datagram

        assert [loggable_frame(r) for r in taps[1]] == [loggable_frame(r) for r in taps[0]]
        for d in datagrams:
            st = FrameStats()
            got = parse_datagram(make_mav(1, 1, key), d, st)
            assert [m.get_type() for m in got] == ["SET_ACTUATOR_CONTROL_TARGET", "SET_ATTITUDE_TARGET"], st


def test_weights_out_then_in_and_a_named_reference(tmp_path):
    """uav-ctl against uav-sitl directly: learn and save the weights, then fly them (no learning) on
    the hover reference."""
    from controller.factory import load_gains
    from controller.games import position_game
    from controller.gare import relative_error, solve_gare

    from sitl_sim.link import free_udp_port

    def flight(*ctl_args, duration):
        vport, cport = free_udp_port(), free_udp_port()
        sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote",
                                 f"127.0.0.1:{cport}", "--lockstep", "--duration", f"{duration + 10:g}", "--quiet"])
        try:
            res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration",
                                  f"{duration:g}", "--quiet", "--no-zenoh", *ctl_args], capture_output=True, text=True, timeout=120)
        finally:
            sitl.terminate()
            sitl.wait(timeout=10)
        assert res.returncode == 0, res.stderr
        return res

    weights = tmp_path / "w.json"
    flight("--weights-out", str(weights), duration=30)
    K1, K2 = load_gains(str(weights))
    assert relative_error(K1, solve_gare(position_game(NominalModel())).K) < 0.02
    summary = tmp_path / "s.json"
    flight("--weights-in", str(weights), "--no-learn", "--reference", "hover", "--json", str(summary), duration=12)
    d = json.loads(summary.read_text())
    assert d["ticks"] >= 1200 and d["max_pos_after_10s"] < 0.5  # settled on the hover point
    bad = tmp_path / "bad.json"
    bad.write_text('{"position": {"K": [[1, 2]]}}')
    res = subprocess.run([str(BIN / "uav-ctl"), "--no-zenoh", "--weights-in", str(bad)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "bad.json" in res.stderr


@pytest.mark.parametrize("extra,ctl_says,fly_says", [
    ([], "uav-ctl: learner: model-free (no model: the game of the vehicle flown), r3f2 solver (the default; "
         "--learner paper for the paper's nominal estimate)", "r3f2-irl with the model-free learner, lockstep"),
    (["--learner", "paper"], "uav-ctl: learner: the paper's nominal estimate (v through the vehicle file), r3f2 "
                             "solver (--learner paper)", "r3f2-irl with the paper's nominal learner, lockstep"),
], ids=["default", "paper"])
def test_uav_fly_says_which_learner_flew_and_both_j(tmp_path, extra, ctl_says, fly_says):
    res = subprocess.run([str(BIN / "uav-fly"), "--no-zenoh", "--no-log", "--duration", "3", *extra],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    assert ctl_says in res.stderr.splitlines(), res.stderr[-2000:]
    assert fly_says in res.stdout, res.stdout
    # ours beside the paper's Table 2 (r3f2-irl's: J̄₁ 7.6775, J̄₂ 0.0582)
    assert re.search(r"J1 = [0-9.]+ \(the paper's 7\.6775\)\s+J2 = [0-9.]+ \(the paper's 0\.0582; its Table 2", res.stdout)
