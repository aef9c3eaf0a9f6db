"""The ceiling of any pymavlink lockstep loop on this machine: a bare two-process ping-pong.

One process plays the vehicle (ATTITUDE + LOCAL_POSITION_NED packed by pymavlink into one UDP
datagram), the other the companion (parses it with pymavlink, answers one SET_ATTITUDE_TARGET); each
waits for the other's datagram in a blocking ``recvfrom``. Nothing else happens: no physics, no
controller, no log. Round trips per second are the most a lockstep flight at one exchange per control
period can do with the same messages, sockets and interpreter *when it sleeps while it waits* (the loop
issue's ceiling); ``uav-bench loop`` and ``uav-bench sitl`` report their figures as a fraction of it,
measured in the same run.

With ``busy_poll`` both sides poll a non-blocking socket instead of sleeping, as ``uav-ctl`` and
``uav-sitl --lockstep`` do while they wait. Where a sleep is dear (a VM whose idle vCPU exits to the
host) this is the higher figure, and the benchmarks report it beside the other.

``python -m tools.mavlink_ceiling echo PORT PEER_PORT [busy-poll]`` is the companion side (started by
:func:`ping_pong`); loopback only.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

from sitl_sim.link import free_udp_port

WARMUP = 200  # round trips before the clock starts (imports, caches, the partner's start)
TIMEOUT_S = 20.0  # a side that hears nothing this long gives up (a busy-polling echo must not outlive its partner)


def _mav():  # noqa: ANN202 - pymavlink's MAVLink
    from pymavlink.dialects.v20 import common as m2

    mav = m2.MAVLink(None, 1, 1)
    mav.robust_parsing = True
    return m2, mav


def _recv(sock: socket.socket, busy_poll: bool) -> bytes:
    """One datagram: a blocking ``recv`` (the socket's own timeout), or with ``busy_poll`` a
    non-blocking one tried until it gives a datagram; TimeoutError after :data:`TIMEOUT_S` either way."""
    if not busy_poll:
        return sock.recv(65535)
    end = time.monotonic() + TIMEOUT_S
    while True:
        try:
            return sock.recv(65535)
        except BlockingIOError:
            if time.monotonic() > end:
                raise TimeoutError(f"no datagram in {TIMEOUT_S:g} s") from None


def echo(port: int, peer: int, busy_poll: bool = False) -> None:
    """The companion side: answer every telemetry datagram with one SET_ATTITUDE_TARGET, until a
    datagram of zero bytes (or :data:`TIMEOUT_S` without one)."""
    m2, mav = _mav()
    mav.srcSystem, mav.srcComponent = 245, 191
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.sendto(b"ready", ("127.0.0.1", peer))
    sock.settimeout(0.0 if busy_poll else TIMEOUT_S)  # (0.0: non-blocking)
    while True:
        try:
            data = _recv(sock, busy_poll)
        except TimeoutError:
            break  # the partner is gone
        if not data:
            break
        t_ms = 0
        for msg in mav.parse_buffer(data) or []:
            t_ms = msg.time_boot_ms
        out = m2.MAVLink_set_attitude_target_message(t_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
        sock.sendto(out.pack(mav), ("127.0.0.1", peer))
    sock.close()


def ping_pong(round_trips: int = 3000, busy_poll: bool = False) -> dict:
    """Round trips per second between this process (the vehicle side) and an echo process, both
    sleeping in ``recv`` while they wait or (``busy_poll``) both polling."""
    m2, mav = _mav()
    port, peer = free_udp_port(), free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(TIMEOUT_S)
    proc = subprocess.Popen([sys.executable, "-m", "tools.mavlink_ceiling", "echo", str(peer), str(port),
                             *(["busy-poll"] if busy_poll else [])],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        sock.recv(16)  # "ready": bound
        if busy_poll:
            sock.settimeout(0.0)  # non-blocking
        t0 = None
        for i in range(WARMUP + round_trips):
            if i == WARMUP:
                t0 = time.perf_counter()
            t_ms = 10 * i
            buf = (m2.MAVLink_attitude_message(t_ms, 0.01, -0.02, 0.5, 0.001, 0.002, 0.003).pack(mav)
                   + m2.MAVLink_local_position_ned_message(t_ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(mav))
            sock.sendto(buf, ("127.0.0.1", peer))
            for msg in mav.parse_buffer(_recv(sock, busy_poll)) or []:
                assert msg.time_boot_ms == t_ms, "the echo answered another step"
        wall = time.perf_counter() - t0
        sock.sendto(b"", ("127.0.0.1", peer))
        proc.wait(timeout=10)
    finally:
        sock.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {"round_trips": round_trips, "wait": "busy-poll" if busy_poll else "sleep", "wall_s": wall,
            "round_trips_per_s": round_trips / wall, "realtime_factor_at_100_hz": round_trips * 0.01 / wall}


if __name__ == "__main__":
    if len(sys.argv) in (4, 5) and sys.argv[1] == "echo" and sys.argv[4:] in ([], ["busy-poll"]):
        echo(int(sys.argv[2]), int(sys.argv[3]), busy_poll=len(sys.argv) == 5)
    else:
        raise SystemExit("usage: python -m tools.mavlink_ceiling echo PORT PEER_PORT [busy-poll] (started by uav-bench)")
