"""``uav-faultproxy``: a UDP proxy between the vehicle and the companion that injects link faults.

Topology (all on loopback)::

    uav-sitl --remote 127.0.0.1:UP  <->  [UP  proxy  DOWN]  <->  uav-ctl --connect udpin:127.0.0.1:CTL
    (the vehicle's --local is VEH)            forwards UP -> CTL and DOWN -> VEH

Per direction (``up`` = vehicle -> companion, ``down`` = companion -> vehicle): loss, delay with
jitter, duplication, reordering, replays (a copy 0.5-3 s later), corruption (one random byte flipped), NaN injection (one float field
of one frame set to NaN or ±Inf and the frame re-packed with a valid CRC: a faulty sensor or a
broken sender, which a CRC cannot catch), blackouts (time windows with nothing through), and a
flood of garbage datagrams at both endpoints. Everything is seeded, so a
fault run can be repeated; the counters come out as JSON.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import random
import select
import signal
import socket
import sys
import time
from dataclasses import asdict, dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from tools.cli_errors import (INPUT_ERRORS, check_writable, describe, fail, local_port, non_negative, positive,
                              remote_port)


@dataclass
class LinkFaults:
    """Faults of one direction; probabilities per datagram, times in seconds."""

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    nan: float = 0.0  # per datagram: a float field of one (unsigned) frame becomes NaN or ±Inf, CRC valid
    replay: float = 0.0  # per datagram: a copy is sent again 0.5-3 s later (a replay attack)
    blackouts: list[tuple[float, float]] = field(default_factory=list)  # (start, duration) from proxy start

    def validate(self, name: str) -> None:
        for k in ("loss", "duplicate", "reorder", "corrupt", "nan", "replay"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} {k} must be a probability 0..1, got {v}")
        if self.delay < 0 or self.jitter < 0:
            raise ValueError(f"{name} delay and jitter must be >= 0 s")


@dataclass
class ProxyStats:
    received: int = 0
    forwarded: int = 0
    lost: int = 0
    blacked_out: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    nan_injected: int = 0
    nan_fields: dict[str, int] = field(default_factory=dict)  # "MESSAGE.field" -> frames poisoned there
    replayed: int = 0
    garbage_sent: int = 0


class FaultProxy:
    """Forward UP <-> DOWN with faults; :meth:`run` until :meth:`stop` or the duration."""

    def __init__(self, up: tuple[str, int], down: tuple[str, int], vehicle: tuple[str, int], companion: tuple[str, int],
                 faults_up: LinkFaults, faults_down: LinkFaults, garbage_rate: float = 0.0, seed: int = 0) -> None:
        faults_up.validate("up")
        faults_down.validate("down")
        self.rng = random.Random(seed)
        self.s_up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s_down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s, a in ((self.s_up, up), (self.s_down, down)):
            s.setblocking(False)
            try:
                s.bind(a)
            except OSError as exc:
                self.close()
                raise OSError(exc.errno, f"cannot bind UDP {a[0]}:{a[1]} ({exc.strerror})") from None
        self.vehicle, self.companion = vehicle, companion
        self.faults = {"up": faults_up, "down": faults_down}
        self.stats = {"up": ProxyStats(), "down": ProxyStats()}
        self.garbage_rate = garbage_rate
        self._heap: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
        self._n = 0
        self._held: dict[str, tuple[bytes, tuple[str, int], socket.socket] | None] = {"up": None, "down": None}
        self._stop = False
        self.t0 = time.monotonic()
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True

    @property
    def ports(self) -> tuple[int, int]:
        return self.s_up.getsockname()[1], self.s_down.getsockname()[1]

    def stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        self.s_up.close()
        self.s_down.close()

    def _schedule(self, at: float, sock: socket.socket, data: bytes, dest: tuple[str, int]) -> None:
        self._n += 1
        heapq.heappush(self._heap, (at, self._n, sock, data, dest))

    def _inject(self, direction: str, data: bytes, now: float) -> None:
        f, st = self.faults[direction], self.stats[direction]
        st.received += 1
        sock, dest = (self.s_down, self.companion) if direction == "up" else (self.s_up, self.vehicle)
        t = now - self.t0
        if any(a <= t < a + d for a, d in f.blackouts):
            st.blacked_out += 1
            return
        if self.rng.random() < f.loss:
            st.lost += 1
            return
        if self.rng.random() < f.corrupt and data:
            b = bytearray(data)
            b[self.rng.randrange(len(b))] ^= 1 << self.rng.randrange(8)
            data = bytes(b)
            st.corrupted += 1
        if f.nan > 0 and self.rng.random() < f.nan:
            poisoned = self._poison(data)
            if poisoned is not None:
                data, where = poisoned
                st.nan_injected += 1
                st.nan_fields[where] = st.nan_fields.get(where, 0) + 1
        if self.rng.random() < f.reorder and self._held[direction] is None:
            self._held[direction] = (data, dest, sock)  # goes out after the next datagram
            st.reordered += 1
            return
        if f.replay > 0 and self.rng.random() < f.replay:
            self._schedule(now + self.rng.uniform(0.5, 3.0), sock, data, dest)
            st.replayed += 1
        copies = 2 if self.rng.random() < f.duplicate else 1
        st.duplicated += copies - 1
        for _ in range(copies):
            delay = max(0.0, f.delay + self.rng.uniform(-f.jitter, f.jitter))
            self._schedule(now + delay, sock, data, dest)
        held = self._held[direction]
        if held is not None:
            self._held[direction] = None
            self._schedule(now + max(0.0, f.delay) + 1e-4, held[2], held[0], held[1])

    def _poison(self, data: bytes) -> tuple[bytes, str] | None:
        """The datagram with one float field of one frame set to NaN/±Inf, re-packed with its own
        ids and sequence number (a valid CRC), and which field ("ATTITUDE.roll"); None if no unsigned
        frame has a float field."""
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - garbage in, nothing to poison
            return None
        candidates = [(i, n) for i, m in enumerate(msgs) if not m.get_header().incompat_flags & 0x01
                      for n, t, k in zip(m.fieldnames, m.fieldtypes, m.array_lengths) if t == "float" and k == 0]
        if not candidates:
            return None
        i, name = self.rng.choice(candidates)
        msg = msgs[i]
        setattr(msg, name, self.rng.choice([float("nan"), float("inf"), float("-inf")]))
        mav = mavlink2.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent())
        mav.seq = msg.get_seq()
        parts = [m.get_msgbuf() for m in msgs]
        parts[i] = msg.pack(mav)
        return b"".join(bytes(p) for p in parts), f"{msg.get_type()}.{name}"

    def run(self, duration: float | None = None) -> dict:
        next_garbage = time.monotonic()
        end = None if duration is None else self.t0 + duration
        while not self._stop and (end is None or time.monotonic() < end):
            now = time.monotonic()
            timeout = 0.01
            if self._heap:
                timeout = max(0.0, min(timeout, self._heap[0][0] - now))
            ready, _, _ = select.select([self.s_up, self.s_down], [], [], timeout)
            now = time.monotonic()
            for sock in ready:
                for _ in range(256):
                    try:
                        data, _addr = sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError, ConnectionResetError):
                        break
                    self._inject("up" if sock is self.s_up else "down", data, now)
            while self._heap and self._heap[0][0] <= now:
                _, _, sock, data, dest = heapq.heappop(self._heap)
                try:
                    sock.sendto(data, dest)
                    self.stats["up" if dest == self.companion else "down"].forwarded += 1
                except OSError:
                    pass
            if self.garbage_rate > 0 and now >= next_garbage:
                for sock, dest in ((self.s_down, self.companion), (self.s_up, self.vehicle)):
                    junk = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 300)))
                    try:
                        sock.sendto(junk, dest)
                        self.stats["up" if dest == self.companion else "down"].garbage_sent += 1
                    except OSError:
                        pass
                next_garbage = now + 1.0 / self.garbage_rate
        return {d: asdict(s) for d, s in self.stats.items()}


def _blackouts(text: str | None) -> list[tuple[float, float]]:
    """--*-blackout T+D[,T+D]: (start, duration) windows [s]."""
    out = []
    for part in (text or "").split(","):
        if part.strip():
            a, _, d = part.partition("+")
            try:
                window = (float(a), float(d))
            except ValueError:
                window = (math.nan, math.nan)
            if not all(math.isfinite(v) and v >= 0 for v in window):
                raise ValueError(f"blackout {part.strip()!r}: expected START+DURATION in seconds (>= 0), "
                                 "e.g. 5+2 or 5+2,20+1")
            out.append(window)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-faultproxy", description=__doc__.splitlines()[0])
    p.add_argument("--up", type=local_port, default=0, help="port the vehicle sends to (its --remote); 0 = free")
    p.add_argument("--down", type=local_port, default=0, help="port the companion hears from and answers to; 0 = free")
    p.add_argument("--vehicle", required=True, metavar="PORT", type=remote_port, help="the vehicle's --local port")
    p.add_argument("--companion", required=True, metavar="PORT", type=remote_port, help="the companion's udpin port")
    for d in ("up", "down", "both"):
        p.add_argument(f"--{d}-loss", type=float)
        p.add_argument(f"--{d}-delay", type=non_negative, help="[s]")
        p.add_argument(f"--{d}-jitter", type=non_negative, help="[s], uniform ±")
        p.add_argument(f"--{d}-duplicate", type=float)
        p.add_argument(f"--{d}-reorder", type=float)
        p.add_argument(f"--{d}-corrupt", type=float)
        p.add_argument(f"--{d}-nan", type=float, help="probability per datagram of a NaN/Inf float field (valid CRC)")
        p.add_argument(f"--{d}-replay", type=float, help="probability per datagram of a copy re-sent 0.5-3 s later")
        p.add_argument(f"--{d}-blackout", metavar="T+D[,T+D]", help="windows: start+duration [s] from the proxy start")
    p.add_argument("--garbage-rate", type=non_negative, default=0.0, help="garbage datagrams per second at each endpoint")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=positive)
    p.add_argument("--json", metavar="FILE", help="write the counters here at exit")
    args = p.parse_args(argv)

    def faults(d: str) -> LinkFaults:
        get = lambda k: getattr(args, f"{d}_{k}") if getattr(args, f"{d}_{k}") is not None else getattr(args, f"both_{k}")  # noqa: E731
        return LinkFaults(loss=get("loss") or 0.0, delay=get("delay") or 0.0, jitter=get("jitter") or 0.0,
                          duplicate=get("duplicate") or 0.0, reorder=get("reorder") or 0.0, corrupt=get("corrupt") or 0.0,
                          nan=get("nan") or 0.0, replay=get("replay") or 0.0,
                          blackouts=_blackouts(get("blackout")))

    try:
        if args.json:
            check_writable(args.json, "--json")
        up_faults, down_faults = faults("up"), faults("down")
    except INPUT_ERRORS as exc:
        return fail("uav-faultproxy", exc)
    try:
        proxy = FaultProxy(("127.0.0.1", args.up), ("127.0.0.1", args.down), ("127.0.0.1", args.vehicle),
                           ("127.0.0.1", args.companion), up_faults, down_faults, args.garbage_rate, args.seed)
    except ValueError as exc:
        return fail("uav-faultproxy", exc)
    except OSError as exc:
        return fail("uav-faultproxy", f"{describe(exc)}; is another uav-faultproxy running? choose other --up/--down "
                    "ports (0 picks free ones)")
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: proxy.stop())
    up, down = proxy.ports
    print(f"uav-faultproxy: vehicle -> 127.0.0.1:{up} -> companion :{args.companion}; "
          f"companion -> 127.0.0.1:{down} -> vehicle :{args.vehicle}", file=sys.stderr, flush=True)
    try:
        stats = proxy.run(args.duration)
    finally:
        proxy.close()
    text = json.dumps(stats, indent=1)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text)
    print(text, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
