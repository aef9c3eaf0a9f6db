"""The ceiling of any pymavlink lockstep loop on this machine: a bare two-process ping-pong.

One process plays the vehicle (ATTITUDE + LOCAL_POSITION_NED packed by pymavlink into one UDP
datagram), the other the companion (parses it with pymavlink, answers one SET_ATTITUDE_TARGET); each
waits for the other's datagram in a blocking ``recvfrom``. Nothing else happens: no physics, no
controller, no log. Round trips per second are the most a lockstep flight at one exchange per control
period can do with the same messages, sockets and interpreter; ``uav-bench loop`` and ``uav-bench
sitl`` report their figures as a fraction of it, measured in the same run.

``python -m tools.mavlink_ceiling echo PORT PEER_PORT`` is the companion side (started by
:func:`ping_pong`); loopback only.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

from sitl_sim.link import free_udp_port

WARMUP = 200  # round trips before the clock starts (imports, caches, the partner's start)


def _mav():  # noqa: ANN202 - pymavlink's MAVLink
    from pymavlink.dialects.v20 import common as m2

    mav = m2.MAVLink(None, 1, 1)
    mav.robust_parsing = True
    return m2, mav


def echo(port: int, peer: int) -> None:
    """The companion side: answer every telemetry datagram with one SET_ATTITUDE_TARGET, until a
    datagram of zero bytes."""
    m2, mav = _mav()
    mav.srcSystem, mav.srcComponent = 245, 191
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.sendto(b"ready", ("127.0.0.1", peer))
    while True:
        data = sock.recv(65535)
        if not data:
            break
        t_ms = 0
        for msg in mav.parse_buffer(data) or []:
            t_ms = msg.time_boot_ms
        out = m2.MAVLink_set_attitude_target_message(t_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
        sock.sendto(out.pack(mav), ("127.0.0.1", peer))
    sock.close()


def ping_pong(round_trips: int = 3000) -> dict:
    """Round trips per second between this process (the vehicle side) and an echo process."""
    m2, mav = _mav()
    port, peer = free_udp_port(), free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(20.0)
    proc = subprocess.Popen([sys.executable, "-m", "tools.mavlink_ceiling", "echo", str(peer), str(port)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        sock.recv(16)  # "ready": bound
        t0 = None
        for i in range(WARMUP + round_trips):
            if i == WARMUP:
                t0 = time.perf_counter()
            t_ms = 10 * i
            buf = (m2.MAVLink_attitude_message(t_ms, 0.01, -0.02, 0.5, 0.001, 0.002, 0.003).pack(mav)
                   + m2.MAVLink_local_position_ned_message(t_ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(mav))
            sock.sendto(buf, ("127.0.0.1", peer))
            for msg in mav.parse_buffer(sock.recv(65535)) or []:
                assert msg.time_boot_ms == t_ms, "the echo answered another step"
        wall = time.perf_counter() - t0
        sock.sendto(b"", ("127.0.0.1", peer))
        proc.wait(timeout=10)
    finally:
        sock.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {"round_trips": round_trips, "wall_s": wall, "round_trips_per_s": round_trips / wall,
            "realtime_factor_at_100_hz": round_trips * 0.01 / wall}


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "echo":
        echo(int(sys.argv[2]), int(sys.argv[3]))
    else:
        raise SystemExit("usage: python -m tools.mavlink_ceiling echo PORT PEER_PORT (started by uav-bench)")
