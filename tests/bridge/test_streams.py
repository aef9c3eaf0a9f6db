"""Asking for telemetry streams and measuring what arrives (bridge.streams), and a stream link
(tcp:, as ArduPilot's SITL serves) that hands over what has arrived at once."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as m2

from bridge.link import MavutilLink
from bridge.streams import NEEDED, RateMeter, StreamState, data_stream_requests, interval_command


def test_the_requests_are_the_standard_messages_with_their_units():
    cmd = interval_command((1, 1), m2.MAVLINK_MSG_ID_ATTITUDE, 250.0)
    assert cmd.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL and (cmd.target_system, cmd.target_component) == (1, 1)
    assert cmd.param1 == m2.MAVLINK_MSG_ID_ATTITUDE and cmd.param2 == 4000.0  # µs between messages
    groups = {r.req_stream_id for r in data_stream_requests((1, 1), 99.6)}
    assert groups == {m2.MAV_DATA_STREAM_EXTRA1, m2.MAV_DATA_STREAM_POSITION}  # where ArduPilot puts each message
    assert all(r.req_message_rate == 100 and r.start_stop == 1 for r in data_stream_requests((1, 1), 99.6))
    assert set(NEEDED) == {m2.MAVLINK_MSG_ID_ATTITUDE, m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    with pytest.raises(ValueError, match="> 0 Hz"):
        interval_command((1, 1), 30, 0.0)


def test_the_rate_is_measured_on_the_vehicles_clock_and_ignores_repeats():
    m = RateMeter(span=50)
    assert m.rate_hz is None
    for k in range(200):
        m.add(1000 + 8 * k)  # 125 Hz
        m.add(1000 + 8 * k)  # a duplicate
        m.add(900)  # a stamp from the past
    assert m.rate_hz == pytest.approx(125.0)
    st = StreamState("ATTITUDE", 100.0, ack="unsupported", fallback=True, measured_hz=m.rate_hz)
    assert st.describe() == ("ATTITUDE: asked 100 Hz (SET_MESSAGE_INTERVAL unsupported, REQUEST_DATA_STREAM sent); "
                             "125 Hz arriving")


def test_a_tcp_link_hands_over_what_arrived_without_waiting_out_its_timeout():
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    vehicle = m2.MAVLink(None, 1, 1)
    hb = m2.MAVLink_heartbeat_message(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3).pack(vehicle)

    def serve() -> None:
        conn, _ = srv.accept()
        with conn:
            try:
                for _ in range(20):
                    conn.sendall(hb)
                    time.sleep(0.02)
            except OSError:  # the link closed first
                pass

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    link = MavutilLink(f"tcp:127.0.0.1:{port}", 245, 191)
    try:
        got = []
        t0 = time.monotonic()
        while not got and time.monotonic() - t0 < 5.0:
            got = link.recv(3.0)
        took = time.monotonic() - t0
        # it returned with the first heartbeat, long before its 3-s timeout (it used to wait the timeout out,
        # capping the control loop at 20 Hz on ArduPilot's SITL)
        assert got and got[0].get_type() == "HEARTBEAT" and took < 1.5, took
    finally:
        link.close()
        t.join(timeout=5)
        srv.close()


def test_a_vehicle_that_never_sends_a_position_is_given_up_after_the_ready_timeout_with_what_is_missing():
    import copy

    from bridge.companion import Companion, CompanionConfig, CompanionError
    from bridge.link import Vehicle
    from tests.bridge.test_fuzz_companion import _CTRL, PARAMS, V, FakeLink, vehicle_heartbeat

    link = FakeLink({n: PARAMS[n] for n in PARAMS.names()})
    link.vehicle = Vehicle(1, 1, m2.MAV_AUTOPILOT_PX4, m2.MAV_TYPE_QUADROTOR, ("127.0.0.1", 14580))
    link.inbox.append(vehicle_heartbeat())  # a heartbeat, parameters, and never any telemetry
    said: list[str] = []
    comp = Companion(link, copy.deepcopy(_CTRL), CompanionConfig(
        mass=V.body.mass, gravity=V.body.gravity, param_timeout=0.5, ready_timeout=1.0, progress=said.append))
    with pytest.raises(CompanionError, match=r"sent no ATTITUDE and no LOCAL_POSITION_NED in 1 s.*--ready-timeout"):
        comp.run()
    # it asked for both streams first (SET_MESSAGE_INTERVAL; unanswered here, so REQUEST_DATA_STREAM too)
    asked = [m for m in link.sent if m.get_msgId() == m2.MAVLINK_MSG_ID_COMMAND_LONG
             and m.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert sorted(int(m.param1) for m in asked) == sorted(list(NEEDED) * Companion.STREAM_ATTEMPTS)  # and repeated
    assert sorted(m.confirmation for m in asked) == sorted(list(range(Companion.STREAM_ATTEMPTS)) * len(NEEDED))
    assert any(m.get_msgId() == m2.MAVLINK_MSG_ID_REQUEST_DATA_STREAM for m in link.sent)
    assert comp.summary()["streams"]["ATTITUDE"]["set_message_interval"] is None


def test_a_lost_stream_request_is_sent_again_until_answered():
    """A lossy link loses the first SET_MESSAGE_INTERVAL of each stream: the companion sends it again
    (confirmation 1) and takes its ACK; nothing falls back to REQUEST_DATA_STREAM. (Unanswered, PX4
    would keep sending LOCAL_POSITION_NED at its own 30 Hz.)"""
    import copy

    from bridge.companion import Companion, CompanionConfig
    from bridge.link import Vehicle
    from tests.bridge.test_fuzz_companion import _CTRL, PARAMS, V, FakeLink, wire

    class LossyLink(FakeLink):
        def send(self, *msgs: m2.MAVLink_message) -> None:
            super().send(*msgs)
            for msg in msgs:  # the first transmission is lost; a repeat is answered
                if msg.get_msgId() == m2.MAVLINK_MSG_ID_COMMAND_LONG and msg.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL \
                        and msg.confirmation > 0:
                    self.inbox.append(wire(m2.MAVLink_command_ack_message(msg.command, m2.MAV_RESULT_ACCEPTED, 0, 0,
                                                                           245, 191)))

    link = LossyLink({n: PARAMS[n] for n in PARAMS.names()})
    link.vehicle = Vehicle(1, 1, m2.MAV_AUTOPILOT_PX4, m2.MAV_TYPE_QUADROTOR, ("127.0.0.1", 14580))
    said: list[str] = []
    comp = Companion(link, copy.deepcopy(_CTRL), CompanionConfig(mass=V.body.mass, gravity=V.body.gravity,
                                                                   progress=said.append))
    comp.STREAM_WAIT = 0.05
    comp._request_streams()
    asked = [(int(m.param1), m.confirmation) for m in link.sent if m.get_msgId() == m2.MAVLINK_MSG_ID_COMMAND_LONG
             and m.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert asked == [(mid, c) for mid in NEEDED for c in (0, 1)]
    assert all(st.ack == "accepted" and st.sent == 2 and not st.fallback for st in comp.streams.values())
    assert not any(m.get_msgId() == m2.MAVLINK_MSG_ID_REQUEST_DATA_STREAM for m in link.sent)
    assert any("(sent 2 times)" in s for s in said)
