"""The fault-injection proxy does what it is told, seeded."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from tools.faultproxy import FaultProxy, LinkFaults


def _sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def _run(faults_up: LinkFaults, n: int = 2000, garbage: float = 0.0):
    veh, comp = _sock(), _sock()
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", 0), veh.getsockname(), comp.getsockname(), faults_up,
                       LinkFaults(), garbage_rate=garbage, seed=42)
    th = threading.Thread(target=proxy.run, daemon=True)
    th.start()
    up, _ = proxy.ports
    got = []

    def receive():  # concurrently: a UDP buffer holds only a few hundred datagrams
        while True:
            try:
                data, _ = comp.recvfrom(100)
                got.append(data)
            except socket.timeout:
                return

    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    try:
        for i in range(n):
            veh.sendto(i.to_bytes(4, "big"), ("127.0.0.1", up))
            if i % 20 == 0:
                time.sleep(0.002)
        rx.join(10)
    finally:
        proxy.stop()
        th.join(5)
        proxy.close()
        veh.close()
        comp.close()
    return got, proxy.stats["up"]


def test_clean_link_forwards_everything_in_order():
    got, st = _run(LinkFaults(), n=500)
    assert [int.from_bytes(g, "big") for g in got] == list(range(500)) and st.forwarded == 500


def test_loss_duplication_and_corruption_rates_are_as_asked():
    got, st = _run(LinkFaults(loss=0.1, duplicate=0.05, corrupt=0.05))
    assert st.lost == pytest.approx(200, abs=60) and st.duplicated == pytest.approx(90, abs=40)
    assert st.corrupted == pytest.approx(90, abs=40)
    assert len(got) == st.received - st.lost + st.duplicated


def test_delay_jitter_and_reordering():
    veh = _sock()
    got, st = _run(LinkFaults(delay=0.02, jitter=0.01, reorder=0.1), n=400)
    seq = [int.from_bytes(g, "big") for g in got if len(g) == 4]
    assert sorted(seq) == list(range(400)) and seq != list(range(400)) and st.reordered > 10
    veh.close()


def test_a_blackout_lets_nothing_through():
    got, st = _run(LinkFaults(blackouts=[(0.0, 30.0)]), n=200)
    assert got == [] and st.blacked_out == 200


def test_nan_injection_repacks_one_float_field_with_a_valid_crc_and_leaves_signed_frames_alone():
    import math

    from pymavlink.dialects.v20 import common as m2

    from bridge.framing import make_mav, pack

    tx = make_mav(1, 1)
    datagram = pack(tx, m2.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
                    m2.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0))
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", 0), ("127.0.0.1", 9), ("127.0.0.1", 9), LinkFaults(), LinkFaults())
    try:
        results = [proxy._poison(datagram) for _ in range(20)]
        signed = pack(make_mav(1, 1, b"k" * 32), m2.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        assert proxy._poison(signed) is None
    finally:
        proxy.close()
    for data, where in results:
        # still valid MAVLink, by stock pymavlink's decoder (not ours): strict parsing raises on a bad
        # CRC; only the values are wrong
        rx = m2.MAVLink(None, 255, 190)
        msgs = rx.parse_buffer(data) or []
        assert rx.total_receive_errors == 0 and rx.buf_len() == 0 and len(msgs) == 2
        assert bytes(msgs[0].get_msgbuf()) + bytes(msgs[1].get_msgbuf()) == data  # every byte is in a frame
        bad = [(m.get_type(), n) for m in msgs for n in m.fieldnames
               if isinstance(getattr(m, n), float) and not math.isfinite(getattr(m, n))]
        assert len(bad) == 1 and where == ".".join(bad[0])  # the proxy says which field it poisoned
        assert [m.get_type() for m in msgs] == ["ATTITUDE", "LOCAL_POSITION_NED"]
        assert [(m.get_seq(), m.get_srcSystem(), m.get_srcComponent()) for m in msgs] == [(0, 1, 1), (1, 1, 1)]
