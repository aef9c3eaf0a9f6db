"""The companion's MAVLink link: connection strings, locking onto one vehicle, counters.

- ``udpin:HOST:PORT`` (default ``udpin:0.0.0.0:14540``, PX4 SITL's offboard port) binds and answers
  the vehicle it locked onto; ``udpout:HOST:PORT`` sends to the vehicle from a free local port.
  Both parse each datagram on its own (:mod:`bridge.framing`).
- ``tcp:HOST:PORT`` and serial devices (``/dev/ttyACM0[,BAUD]``) go through pymavlink's mavutil,
  which frames the byte stream.

The link locks onto the first autopilot heartbeat (or the system id asked for): from then on only
that system, from that address, is listened to, and setpoints go nowhere else — garbage or another
sender never moves where they go. This is the only module of ``bridge`` with sockets.
"""

from __future__ import annotations

import os
import select
import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from bridge.framing import FrameStats, make_mav, pack_field_frames, pack_frames, parse_datagram

ONBOARD_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


class LinkError(OSError):
    """The link cannot be opened or the vehicle cannot be reached; the message says what to do."""


@dataclass
class ConnStats(FrameStats):
    """Counters of the companion's link."""

    foreign: int = 0  # valid frames from anyone but the locked vehicle
    unlocked: int = 0  # valid frames before a vehicle was locked onto that did not lock it (not its heartbeat)
    accepted: int = 0  # frames of the locked vehicle handed to the companion (and to the log's tap)
    frames_sent: int = 0
    send_errors: int = 0


@dataclass(frozen=True)
class Vehicle:
    """The vehicle the link locked onto."""

    sysid: int
    compid: int
    autopilot: int
    vtype: int
    address: object


def _is_autopilot(hb: mavlink2.MAVLink_message) -> bool:
    return hb.autopilot != mavlink2.MAV_AUTOPILOT_INVALID and hb.type not in (
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_TYPE_GIMBAL)


class MavLink:
    """Base: ``recv(timeout)`` -> messages of the locked vehicle; ``send(*msgs)``; ``vehicle``."""

    def __init__(self, sysid: int, compid: int, signing_key: bytes | None, want_sysid: int | None) -> None:
        self.stats = ConnStats()
        self.mav = make_mav(sysid, compid, signing_key)
        self.vehicle: Vehicle | None = None
        self.want_sysid = want_sysid
        self.tap = None  # callable([(direction, msg, raw_frame, t_ns), ...]) for logs: every frame kept and sent
        self._tapped: list[tuple] = []  # frames for the tap, handed over by flush_taps (see there)
        #: ids of period messages whose fields the receiver never reads: a UDP link checks their frames and
        #: returns them undecoded (bridge.hot_frames.Unread; the log still gets every byte)
        self.unread: frozenset[int] = frozenset()

    def _filter(self, msg: mavlink2.MAVLink_message, addr: object) -> bool:
        """Keep only the locked vehicle's frames; lock on the first autopilot heartbeat."""
        v = self.vehicle
        if v is None:
            if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_HEARTBEAT and _is_autopilot(msg) and (
                self.want_sysid is None or msg.get_srcSystem() == self.want_sysid
            ):
                self.vehicle = Vehicle(msg.get_srcSystem(), msg.get_srcComponent(), msg.autopilot, msg.type, addr)
                return True
            self.stats.unlocked += 1
            return False
        if msg.get_srcSystem() != v.sysid or (addr is not None and addr != v.address):
            self.stats.foreign += 1
            return False
        return True

    def _keep(self, msgs: list, addr: object, out: list) -> None:
        """Append to ``out`` the frames of ``msgs`` (one read, from ``addr``; None: a stream's) that
        :meth:`_filter` keeps, counted and handed to the tap. From the locked vehicle's own address only
        the sysid is left to test, so that is all that is tested."""
        v = self.vehicle
        locked = v is not None and (addr is None or addr == v.address)
        for msg in msgs:
            if locked:
                if msg.get_srcSystem() != v.sysid:
                    self.stats.foreign += 1
                    continue
            elif not self._filter(msg, addr):
                continue
            out.append(msg)
            self.stats.accepted += 1
            if self.tap is not None:
                self._tapped.append(("in", msg, msg.get_msgbuf(), time.time_ns()))

    def _send(self, msgs: tuple, write) -> None:  # noqa: ANN001 - write(bytes) of the transport
        """Pack (one write for all frames), count, and hand every frame sent to the tap."""
        self._write(pack_frames(self.mav, *msgs), msgs, write)

    def _write(self, parts: list[bytes], msgs, write) -> None:  # noqa: ANN001 - msgs: the messages or Nones
        """Write packed frames in one call, count them, and hand each (with its message) to the tap."""
        try:
            write(b"".join(parts))
            self.stats.frames_sent += len(parts)
        except OSError:
            self.stats.send_errors += 1
            return
        if self.tap is not None:
            now = time.time_ns()
            self._tapped.extend(("out", msg, raw, now) for msg, raw in zip(msgs, parts))

    def send_fields(self, items: list[tuple[type, tuple]]) -> None:
        """:meth:`send` of ``cls(*fields)`` for each ``(cls, fields)`` (the constructor's order). A UDP link
        packs them without making the messages (the same bytes; a tap gets None for each message)."""
        self.send(*[cls(*fields) for cls, fields in items])

    def flush_taps(self) -> None:
        """Hand the frames kept and sent since the last call to the tap, in their order, each with the
        time it arrived or left [ns]. Every ``recv`` starts with it; the companion calls it after a tick's
        setpoints are out, so a log's work on the frames is off the path from telemetry to setpoint."""
        if self._tapped:
            tapped, self._tapped = self._tapped, []
            if self.tap is not None:
                self.tap(tapped)

    def close(self) -> None: ...


class UdpLink(MavLink):
    """udpin / udpout over one UDP socket, each datagram parsed on its own."""

    def __init__(self, bind: tuple[str, int], remote: tuple[str, int] | None, sysid: int, compid: int,
                 signing_key: bytes | None = None, want_sysid: int | None = None, spin: float = 0.0003) -> None:
        super().__init__(sysid, compid, signing_key, want_sysid)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise LinkError(exc.errno, f"cannot bind UDP {bind[0]}:{bind[1]} ({exc.strerror}); is another "
                            "companion (uav-ctl, MAVSDK, MAVProxy) using it? choose another --connect port") from None
        self.sock.setblocking(False)
        self.remote = remote
        self.spin = spin  # [s] busy-poll before sleeping (see recv)

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv(self, timeout: float) -> list[mavlink2.MAVLink_message]:
        """Valid frames of the locked vehicle from every datagram waiting (first wait up to timeout).

        It busy-polls for ``spin`` seconds before sleeping: a lockstep vehicle answers within a few
        hundred µs, and a sleep costs a scheduler wake-up each tick.
        """
        self.flush_taps()
        out: list[mavlink2.MAVLink_message] = []
        spin_end = time.monotonic() + min(self.spin, timeout)
        while True:
            ready, _, _ = select.select([self.sock], [], [], 0.0)
            if ready or time.monotonic() >= spin_end:
                break
        if not ready:
            ready, _, _ = select.select([self.sock], [], [], max(timeout - self.spin, 0.0))
        if not ready:
            return out
        for _ in range(512):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionResetError:
                continue
            self.stats.datagrams += 1
            self.stats.bytes += len(data)
            msgs = parse_datagram(self.mav, data, self.stats, self.unread)
            if self.remote is not None and self.vehicle is None and addr != self.remote:
                self.stats.foreign += len(msgs)  # udpout: only the address we send to may become the vehicle
                continue
            self._keep(msgs, addr, out)
        return out

    def _to(self):  # noqa: ANN202
        """The write of one datagram to the vehicle (or the remote udpout sends to); None before either is known
        (udpin: nowhere to send yet)."""
        dest = self.vehicle.address if self.vehicle is not None else self.remote
        return None if dest is None else (lambda buf: self.sock.sendto(buf, dest))

    def send(self, *msgs: mavlink2.MAVLink_message) -> None:
        write = self._to()
        if write is not None:
            self._send(msgs, write)

    def send_fields(self, items: list[tuple[type, tuple]]) -> None:
        write = self._to()
        if write is not None:
            self._write(pack_field_frames(self.mav, items), [None] * len(items), write)

    def close(self) -> None:
        self.flush_taps()
        self.sock.close()


class MavutilLink(MavLink):
    """tcp: and serial through pymavlink's mavutil (stream framing)."""

    def __init__(self, device: str, sysid: int, compid: int, signing_key: bytes | None = None,
                 want_sysid: int | None = None, baud: int = 57600) -> None:
        super().__init__(sysid, compid, signing_key, want_sysid)
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil  # imported here: mavutil picks its dialect at import time

        try:
            self.conn = mavutil.mavlink_connection(device, baud=baud, source_system=sysid, source_component=compid,
                                                   dialect="common", autoreconnect=False)
        except Exception as exc:  # noqa: BLE001 - mavutil raises many kinds
            raise LinkError(f"cannot open {device}: {exc}") from None
        self.conn.mav = self.mav  # our codec (verified signing) for both directions
        self.mav.robust_parsing = True

    def recv(self, timeout: float) -> list[mavlink2.MAVLink_message]:
        self.flush_taps()
        out = []
        end = time.monotonic() + timeout
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                if out or time.monotonic() >= end:
                    break  # what has arrived goes now: waiting out the timeout would cap the loop at 1/timeout
                time.sleep(0.0005)
                continue
            if isinstance(msg, mavlink2.MAVLink_bad_data):
                self.stats.bad_frames += 1
                continue
            self.stats.frames += 1
            self._keep([msg], None, out)
        return out

    def send(self, *msgs: mavlink2.MAVLink_message) -> None:
        self._send(msgs, self.conn.write)

    def close(self) -> None:
        self.flush_taps()
        self.conn.close()


def open_link(conn: str, sysid: int = 245, compid: int = ONBOARD_COMPID, signing_key: bytes | None = None,
              want_sysid: int | None = None, spin: float = 0.0003) -> MavLink:
    """Open a pymavlink-style connection string (udpin:, udpout:, udp:, tcp:, or a serial device);
    ``spin`` [s]: how long a UDP link busy-polls before it sleeps (0: never; stream links do not)."""
    kind, _, rest = conn.partition(":")
    if kind in ("udpin", "udp", "udpout"):
        host, _, port = rest.rpartition(":")
        try:
            addr = (host or "0.0.0.0", int(port))
        except ValueError:
            raise LinkError(f"--connect {conn!r}: expected {kind}:HOST:PORT") from None
        if kind == "udpout":
            return UdpLink(("0.0.0.0" if addr[0] not in ("127.0.0.1", "localhost") else "127.0.0.1", 0), addr,
                           sysid, compid, signing_key, want_sysid, spin)
        return UdpLink(addr, None, sysid, compid, signing_key, want_sysid, spin)
    if kind in ("tcp", "tcpin") or conn.startswith("/dev/") or conn.upper().startswith("COM"):
        device, _, baud = conn.partition(",")
        return MavutilLink(device, sysid, compid, signing_key, want_sysid, int(baud) if baud else 57600)
    raise LinkError(f"--connect {conn!r}: use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device")
