"""The SITL vehicle process: plant + commander + MAVLink links, in lockstep or real time.

One control period (default 10 ms) per step: commander -> command held by the plant (RK4 at 1 kHz
with the vehicle's rate loop) -> telemetry of the new state, stamped with simulated time.

Lockstep: the step runs when the setpoint stamped for it (time_boot_ms >= the last telemetry stamp)
has arrived. If none arrives within ``lockstep_timeout`` of wall time, the vehicle free-runs, paced
by the clock, until a stamped setpoint catches up again; so a dead controller still meets the
offboard-loss failsafe on simulated time. Armed in the companion's mode, the vehicle waits for a slow
companion instead: as long as it hears from it (anything on the main link) within
``companion_timeout`` of wall time, or, with ``companion_pid`` (uav-fly starts both), as long as that
process lives. A flight's outcome does not depend on how busy the machine is; a dead companion still
meets the failsafe. Real time: paced by the clock, ``speed`` times faster.
"""

from __future__ import annotations

import json
import math
import select
import signal
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pymavlink.dialects.v20 import common as mavlink2

from bridge import events
from bridge.framing import param_from_wire
from sitl_sim import kernels
from sitl_sim import mavlink_vehicle as mv
from sitl_sim.autopilot import FORCE_MAGIC, RESULT_ACCEPTED, RESULT_DENIED, RESULT_UNSUPPORTED, SEV_WARNING
from sitl_sim.firmware import FIRMWARES, make_firmware
from sitl_sim.link import TcpServerEndpoint, UdpEndpoint
from sitl_sim.plant import make_plant
from sitl_sim.scenario import make_scenario
from sitl_sim.sensors import Measurement, Sensors, load_sensors
from sitl_sim.vehicle import VehicleParams, load_vehicle

EVENT_SEQUENCE_PERIOD = 3.0  # [s] CURRENT_EVENT_SEQUENCE, as PX4 sends it (measured: every 3 s)


@dataclass
class SitlConfig:
    """How to run the vehicle. Addresses are (host, port); port 0 picks a free one."""

    local: tuple[str, int] = ("0.0.0.0", 14580)
    remote: tuple[str, int] = ("127.0.0.1", 14540)
    model: str = "paper"
    scenario: str = "paper"
    lockstep: bool = False
    speed: float = 1.0
    sysid: int = 1
    compid: int = 1
    signing_key: bytes | None = field(default=None, repr=False)
    gcs: tuple[str, int] | None = None
    gcs_local: tuple[str, int] = ("0.0.0.0", 0)
    vehicle_file: str | None = None
    disturbance_file: str | None = None
    duration: float | None = None
    control_period: float = 0.01
    physics_rate: float = 1000.0
    lockstep_timeout: float = 0.5
    lockstep_spin: float = 0.0003  # [s] busy-poll this long before sleeping in select (latency vs CPU)
    # lockstep, armed in the companion's mode: wait for a slow companion while this process lives, or
    # without a pid, while it was heard within companion_timeout [s] of wall time (0: never wait)
    companion_pid: int | None = None
    companion_timeout: float = 10.0
    allow_sysids: tuple[int, ...] | None = None  # commands and setpoints only from these system ids (None: any)
    allow_compids: tuple[int, ...] | None = None  # ... and only from these component ids (None: any)
    summary_json: str | None = None
    truth_log: str | None = None  # MCAP file of the ground truth (evaluation only; never sent)
    sensors: str | None = None  # what the estimator reports instead of the truth: a preset or a TOML file
    sensor_seed: int = 0
    zenoh_connect: tuple[str, ...] = ()  # publish uav/<sysid>/sitl/status to these Zenoh peers (opt-in)
    gcs_decimation: int = 10  # telemetry to the GCS link every n-th step
    firmware: str = "px4"  # the autopilot personality (sitl_sim.firmware): px4 or ardupilot
    tcp: tuple[str, int] | None = None  # serve the main link over TCP here (ArduPilot SITL: 5760), not UDP
    ready_time: float | None = None  # [s] simulated until the vehicle may arm (None: the firmware's default)
    stock_params: bool = False  # px4: without this SITL's UAV_* airframe parameters (a companion sees stock PX4)
    params: tuple[tuple[str, float], ...] = ()  # (NAME, value) set at boot, as a PARAM_SET would (--param)

    def validate(self) -> None:
        if self.firmware not in FIRMWARES:
            raise ValueError(f"--firmware must be one of {', '.join(FIRMWARES)}, got {self.firmware!r}")
        if self.ready_time is not None and not (self.ready_time >= 0 and math.isfinite(self.ready_time)):
            raise ValueError(f"--ready-time must be >= 0 s, got {self.ready_time}")
        if self.stock_params and self.firmware != "px4":
            raise ValueError(f"--stock-params is for --firmware px4 (the {self.firmware} personality has no UAV_* "
                             "parameters); leave it out")
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"--sysid must be 1..255, got {self.sysid}")
        if not self.speed > 0 or not math.isfinite(self.speed):
            raise ValueError(f"--speed must be > 0, got {self.speed}")
        if self.duration is not None and not self.duration > 0:
            raise ValueError(f"--duration must be > 0 s, got {self.duration}")
        if not self.lockstep_timeout > 0:
            raise ValueError(f"--lockstep-timeout must be > 0 s, got {self.lockstep_timeout}")
        if not (self.companion_timeout >= 0 and math.isfinite(self.companion_timeout)):
            raise ValueError(f"--companion-timeout must be >= 0 s, got {self.companion_timeout}")
        if self.companion_pid is not None and (not self.lockstep or self.companion_pid <= 0):
            raise ValueError(f"--companion-pid is for --lockstep and must be a process id > 0, got {self.companion_pid}")
        if not 0 <= self.lockstep_spin < self.lockstep_timeout:
            raise ValueError(f"--lockstep-spin must be >= 0 and below --lockstep-timeout, got {self.lockstep_spin}")
        if not (self.control_period > 0 and math.isfinite(self.control_period)):
            raise ValueError(f"--control-period must be > 0 and finite, got {self.control_period}")
        if not (self.physics_rate >= 1000.0 and math.isfinite(self.physics_rate)):
            raise ValueError(f"--physics-rate must be >= 1000 Hz (RK4 at >= 1 kHz), got {self.physics_rate}")
        from sitl_sim.plant import PaperPlant

        PaperPlant.steps_per_period(self.control_period, self.physics_rate)


@dataclass
class SitlSummary:
    """What happened, printed at exit (and written with --summary-json)."""

    steps: int
    sim_time: float
    scenario_time: float
    wall_time: float
    realtime_factor: float
    lockstep_timeouts: int
    free_steps: int
    companion_waits_s: float  # [s] of wall time lockstep waited beyond lockstep_timeout for a live companion
    flying_free_steps: int  # free steps while armed in the companion's mode (0: the companion flew every step)
    telemetry_resent: int  # samples sent again while lockstep waited for a live companion
    failsafes: int
    touchdown_speed_max: float
    links: dict[str, dict[str, int]]
    profile: dict[str, float]
    final_mode: str
    armed: bool
    exit_reason: str


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and has not ended (a zombie, ended but not yet reaped, has)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: it exists
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):  # no /proc (not Linux): os.kill's answer
        return True


class SitlServer:
    """The simulated vehicle. ``run()`` until --duration, a signal, or ``stop()``."""

    def __init__(self, cfg: SitlConfig, vehicle: VehicleParams | None = None) -> None:
        cfg.validate()
        self.cfg = cfg
        self.vehicle = vehicle or load_vehicle(cfg.vehicle_file)
        self.scenario = make_scenario(cfg.scenario, self.vehicle, cfg.disturbance_file)
        # bind first (a port in use is reported at once), then compile before the vehicle answers
        # anyone: no multi-second stall mid-flight
        self.links: list[UdpEndpoint | TcpServerEndpoint] = []
        if cfg.tcp is not None:
            self.main = TcpServerEndpoint("offboard", cfg.tcp, cfg.sysid, cfg.compid, cfg.signing_key)
        else:
            self.main = UdpEndpoint("offboard", cfg.local, cfg.remote, cfg.sysid, cfg.compid, cfg.signing_key)
        self.links.append(self.main)
        try:
            if cfg.gcs is not None:
                self.links.append(UdpEndpoint("gcs", cfg.gcs_local, cfg.gcs, cfg.sysid, cfg.compid, cfg.signing_key))
            for link in self.links:
                link.peer_allowed = self._allowed_sender  # a refused sender never gets our telemetry
            kernels.warm_up()
        except BaseException:
            for link in self.links:
                link.close()
            raise
        self.plant = make_plant(cfg.model, self.vehicle, ground=self.scenario.ground, physics_rate_hz=cfg.physics_rate)
        self.plant.reset(self.scenario.initial)
        self.firmware = make_firmware(cfg.firmware, self.vehicle, cfg.control_period, cfg.ready_time, cfg.stock_params)
        self.commander = self.firmware  # its modes, arming and failsafes (the name the tests know it by)
        self.params = self.firmware.params
        for name, value in cfg.params:
            if self.params.get(name) is None:
                raise ValueError(f"--param {name}: the {cfg.firmware} personality has no such parameter "
                                 f"(it has {', '.join(self.params.names())})")
            ok, why = self.params.set(name, value)
            if not ok:
                raise ValueError(f"--param {name}={value:g}: {why}")
        self.sensors = Sensors(load_sensors(cfg.sensors), cfg.control_period, cfg.sensor_seed)
        self._sensors_from_start = False  # the error processes restart, seeded, at the scenario's start
        self._sent_ms = 0  # the timestamp the last telemetry carried (a setpoint answers it)
        self._sample_lost = False  # this step's telemetry was lost: lockstep does not wait for an answer
        self._unstreamed = False  # nothing was streamed this step (not asked for yet): lockstep paces by the clock
        self.t = 0.0  # simulated time since boot [s]
        self.steps = 0
        self.lockstep_timeouts = 0
        self.free_steps = 0
        self.companion_waits_s = 0.0
        self.flying_free_steps = 0  # free steps armed in the companion's mode (the flight's own clock ran away)
        self.telemetry_resent = 0  # samples sent again to a companion lockstep waited for
        self._last_items: list = []  # the last telemetry sent on the main link
        self._companion_gone = False
        self._heard_wall = -math.inf  # [s] wall: the last message on the main link (the companion's)
        self._silence_said = False
        self._step_ready = False
        self._free_running = False
        self._stop_reason: str | None = None
        # stop() writes a byte here, so a wait in select() ends at once: Python resumes select() after a
        # signal handler runs (PEP 475), which would hold SIGTERM up to a whole --lockstep-timeout
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._last_hb_sim = -math.inf
        self._last_hb_wall = -math.inf
        self._state = self.plant.state()
        self._wall_start = time.monotonic()
        self._busy = 0.0
        self.profile = {"physics_s": 0.0, "telemetry_s": 0.0, "input_s": 0.0}
        self._hb_key: tuple | None = None
        self._event_seq = -1  # the last EVENT's sequence number (-1: none sent yet)
        self._last_event_seq_sim = -math.inf
        self.zenoh = None
        if cfg.zenoh_connect:
            from bridge.zenoh_telemetry import ZenohSettings, open_session

            self.zenoh = open_session(ZenohSettings(listen=[], connect=list(cfg.zenoh_connect)))
            self._zpub = self.zenoh.declare_publisher(f"uav/{cfg.sysid}/sitl/status")
        self.truth_log = None
        if cfg.truth_log:
            from bridge.mcap_log import FlightLog

            self.truth_log = FlightLog(cfg.truth_log, {"model": cfg.model, "scenario": cfg.scenario,
                                                       "vehicle": self.vehicle.source},
                                       {"vehicle.toml": self.vehicle.to_toml().encode()})
        self._last_reject_text = -math.inf

    # ------------------------------------------------------------------ public
    @property
    def t_ms(self) -> int:
        return int(round(self.t * 1000.0))

    @property
    def scenario_time(self) -> float:
        """[s] since the scenario started; rounded like ``t``, so the same scenario step has the same
        clock whichever step the vehicle was armed on (the disturbance's edges fall on it exactly)."""
        s = self.commander.scenario_started_at
        return 0.0 if s is None else round(self.t - s, 9)

    @property
    def state(self):
        """Truth (ENU/FLU) at the last step, for tests and evaluation; never sent over MAVLink."""
        return self._state

    def stop(self, reason: str = "stopped") -> None:
        """End the loop at once (from a signal handler or another thread too)."""
        self._stop_reason = reason
        try:
            self._wake_w.send(b"x")
        except OSError:  # full (already woken) or closed
            pass

    def close(self) -> None:
        for link in self.links:
            link.close()
        self._wake_r.close()
        self._wake_w.close()
        if self.truth_log is not None:
            self.truth_log.close(self.summary().__dict__)
            self.truth_log = None
        if self.zenoh is not None:
            self._zpub.undeclare()
            self.zenoh.close()
            self.zenoh = None

    # ------------------------------------------------------------------ the loop
    def run(self) -> SitlSummary:
        """Serve until --duration after the scenario start, SIGINT/SIGTERM, or stop()."""
        old = {}
        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda s, f: self.stop(f"signal {signal.Signals(s).name}"))
        except ValueError:  # not in the main thread (tests)
            old = {}
        try:
            self._wall_start = time.monotonic()
            self._send_heartbeat()
            self._send_telemetry()
            if self.cfg.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
        summary = self.summary()
        if self.cfg.summary_json:
            Path(self.cfg.summary_json).write_text(json.dumps(summary.__dict__, indent=2))
        return summary

    def _run_realtime(self) -> None:
        period = self.cfg.control_period / self.cfg.speed
        next_tick = time.monotonic() + period
        while self._stop_reason is None:
            self._wait_until(next_tick)
            if self._stop_reason is not None:
                break
            self.step()
            next_tick += period
            now = time.monotonic()
            if now - next_tick > 0.5:  # far behind (suspended?): do not try to catch up in a burst
                next_tick = now + period

    def _run_lockstep(self) -> None:
        period = self.cfg.control_period
        while self._stop_reason is None:
            start = time.monotonic()
            deadline = start + (period if self._free_running else self.cfg.lockstep_timeout)
            if self._unstreamed:  # nothing to answer (no stream asked for yet): at the clock's pace
                self._wait_until(start + period)
                self._step_ready = True
            elif not self._sample_lost:  # a lost sample gets no answer: step on (deterministically)
                self._wait_until(deadline, until_setpoint=True)
                resent = time.monotonic()
                while not self._step_ready and self._stop_reason is None and self._companion_flies():
                    t0 = time.monotonic()
                    if t0 - resent >= self.cfg.lockstep_timeout and self._last_items:
                        # the same sample again: a companion that lost it or refused it (corrupted on the
                        # way) answers it now; one that has it takes the copy as stale (the same stamp)
                        resent = t0
                        self.main.send_fields(self._last_items)
                        self.telemetry_resent += 1
                    self._wait_until(t0 + min(0.1, self.cfg.lockstep_timeout), until_setpoint=True)  # re-checks often
                    self.companion_waits_s += time.monotonic() - t0
            else:
                self._poll()
                self._step_ready = True
            if self._stop_reason is not None:
                break
            if self._step_ready:
                self._free_running = False
            else:
                if not self._free_running:
                    self.lockstep_timeouts += 1
                    self._free_running = True
                self.free_steps += 1
                if self.commander.armed and self.commander.offboard:
                    self.flying_free_steps += 1
            self.step()

    def _companion_flies(self) -> bool:
        """Whether lockstep waits on for the setpoint: the vehicle is armed in the companion's mode and the
        companion lives (``companion_pid``) or, without a pid, was heard within ``companion_timeout``. Said
        once when it is gone (the vehicle free-runs: its failsafe acts)."""
        if not (self.commander.armed and self.commander.offboard):
            return False
        if self.cfg.companion_pid is not None:
            if self._companion_gone:
                return False
            if process_alive(self.cfg.companion_pid):
                return True
            self._companion_gone = True
            print(f"uav-sitl: the companion (pid {self.cfg.companion_pid}) has ended at t = {self.t:.2f} s: free-running "
                  "at the clock's pace (the offboard-loss failsafe acts)", file=sys.stderr, flush=True)
            return False
        if time.monotonic() - self._heard_wall <= self.cfg.companion_timeout:
            self._silence_said = False
            return True
        if not self._silence_said and self.cfg.companion_timeout > 0:
            self._silence_said = True
            print(f"uav-sitl: nothing from the companion for {self.cfg.companion_timeout:g} s of wall time at t = "
                  f"{self.t:.2f} s: free-running at the clock's pace (the offboard-loss failsafe acts)",
                  file=sys.stderr, flush=True)
        return False

    def _wait_until(self, deadline: float, until_setpoint: bool = False) -> None:
        spin_until = time.monotonic() + (self.cfg.lockstep_spin if until_setpoint else 0.0)
        while self._stop_reason is None:
            self._poll()
            if until_setpoint and self._step_ready:
                return
            now = time.monotonic()
            remaining = deadline - now
            if remaining <= 0:
                return
            if now < spin_until:  # lockstep: the answer is usually a few 100 µs away; a sleep costs a wake-up
                continue
            try:  # (a TCP link's client may have been accepted by the poll above)
                select.select([self._wake_r, *(s for link in self.links for s in link.selectables())], [], [], remaining)
            except InterruptedError:
                pass

    # ------------------------------------------------------------------ one step
    def step(self) -> None:
        """Advance one control period and send the telemetry of the new state."""
        t0 = time.perf_counter()
        dt = self.cfg.control_period
        cmd_was_started = self.commander.scenario_started_at is not None
        command = self.commander.update(self.t, self._state, dt)
        self._flush_events()
        started = self.commander.scenario_started_at is not None
        frozen = self.scenario.frozen_until_start and not started
        if not self.scenario.ground:
            if self.firmware.landing and not self.plant.ground:
                # no ground plane in this scenario: land on the home altitude (z = 0), or below the
                # vehicle if it is already lower, by 0.5 m and the height it needs to stop a fall (2 m/s^2)
                vz = min(float(self._state.velocity[2]), 0.0)
                self.plant.set_ground(True, min(0.0, float(self._state.position[2]) - 0.5 - vz * vz / 4.0))
            elif self.firmware.offboard and self.firmware.armed and self.plant.ground:  # flown again
                self.plant.set_ground(False)
        t1 = time.perf_counter()
        if frozen:
            self.plant.t += dt
        else:
            self.plant.advance(dt, command, self.scenario.disturbance, self.scenario_time if started else -1.0)
        t2 = time.perf_counter()
        self.profile["physics_s"] += t2 - t1
        self.t += dt
        self.t = round(self.t, 9)
        self.steps += 1
        self._step_ready = False
        self._state = self.plant.state()
        self._send_telemetry()
        self.profile["telemetry_s"] += time.perf_counter() - t2
        if self.truth_log is not None:
            st = self._state
            d = (self.scenario.disturbance.sample(np.array([self.scenario_time]))[0] if started
                 else np.zeros(6))
            self.truth_log.record("/truth/state", "uav.sitl.Truth", {
                "t": self.t, "scenario_t": self.scenario_time if started else None, "time_boot_ms": self.t_ms,
                "position": st.position, "velocity": st.velocity, "quaternion": st.quaternion, "euler": st.euler,
                "body_rates": st.body_rates, "euler_rates": st.euler_rates, "acceleration": st.acceleration,
                "thrust": st.thrust, "on_ground": st.on_ground, "d_force": d[:3], "d_torque": d[3:],
                "command_mode": int(command.mode), "command_thrust": command.thrust,
                "command_torque": command.torque if command.torque is not None else np.zeros(3)})
        if self.t - self._last_hb_sim >= 1.0 - 1e-9 or time.monotonic() - self._last_hb_wall >= 1.0:
            self._send_heartbeat()
        if cmd_was_started and self.cfg.duration is not None and self.scenario_time >= self.cfg.duration - 1e-9:
            self.stop("duration reached")
        self._busy += time.perf_counter() - t0

    # ------------------------------------------------------------------ output
    def _broadcast(self, *msgs: mavlink2.MAVLink_message) -> None:
        for link in self.links:
            link.send(*msgs)

    def _send_telemetry(self) -> None:
        if self.commander.scenario_started_at is None:
            # the estimator's errors run from the scenario's start: before it, how many steps go by
            # depends on how fast the companion starts (wall time), and errors drawn then would shift
            # the flight's own by that many draws (two lockstep flights differed in the last digits)
            meas = Measurement(self._state, self.t_ms)
        else:
            if not self._sensors_from_start:
                self.sensors = Sensors(self.sensors.model, self.cfg.control_period, self.cfg.sensor_seed)
                self._sensors_from_start = True
            meas = self.sensors.measure(self._state, self.t_ms)
        self._sample_lost = meas is None
        if meas is None:  # the estimator's output never left the vehicle this period
            return
        streams = self.firmware.streams
        due = None
        if not streams.every_step:  # (PX4's: all of them every step)
            position = self.firmware.has_local_position(self.t)
            due = [mid for mid in mv.TELEMETRY if streams.due(mid, meas.time_ms)
                   and (position or mid != mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]
        items = mv.telemetry_fields(meas.state, meas.time_ms, self.vehicle.body.gravity, due)
        self._unstreamed = not items
        if not items:
            return
        self._sent_ms = meas.time_ms
        self._last_items = items
        self.main.send_fields(items)  # one datagram per step
        hil = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # the truth, where asked (PX4 SIH's ground truth)
        if streams.intervals.get(hil) is not None and streams.due(hil, meas.time_ms):
            self.main.send(mv.hil_state_quaternion(self._state, self.vehicle.body.gravity))
        if len(self.links) > 1 and self.steps % self.cfg.gcs_decimation == 0:
            for link in self.links[1:]:
                link.send_fields(items)

    def _send_heartbeat(self) -> None:
        if self.zenoh is not None:
            c = self.firmware
            self._zpub.put(json.dumps({
                "schema": "uav.sitl.status/1", "t": self.t, "scenario_t": self.scenario_time, "mode": c.mode_label,
                "armed": c.armed, "failsafe": c.failsafe_text, "landed": self._state.on_ground,
                "lockstep_timeouts": self.lockstep_timeouts}).encode())
        self._last_hb_sim = self.t
        self._last_hb_wall = time.monotonic()
        errors = sum(l.stats.bad_crc + l.stats.bad_frames + l.stats.bad_signature for l in self.links)
        wall = max(time.monotonic() - self._wall_start, 1e-9)
        self._broadcast(self.firmware.heartbeat(),
                        *self.firmware.status_messages(errors, int(1000 * self._busy / wall), self._state.on_ground))
        if self._event_seq >= 0 and self.t - self._last_event_seq_sim >= EVENT_SEQUENCE_PERIOD:
            self._last_event_seq_sim = self.t  # PX4: the last event's number every 3 s, once there is one
            self._broadcast(events.MAVLink_current_event_sequence_message(self._event_seq, 0))

    # ------------------------------------------------------------------ input
    def _poll(self) -> None:
        t0 = time.perf_counter()
        self._poll_links()
        self.profile["input_s"] += time.perf_counter() - t0

    def _poll_links(self) -> None:
        for link in self.links:
            for msg, addr in link.poll():
                try:
                    self._handle(link, msg)
                except Exception as exc:  # noqa: BLE001 - input never crashes the vehicle
                    link.stats.rejected_fields += 1
                    now = time.monotonic()
                    if now - self._last_reject_text >= 1.0:  # at most one STATUSTEXT a second
                        self._last_reject_text = now
                        self.commander.say(f"Rejected {msg.get_type()}: {type(exc).__name__}", SEV_WARNING)

    def _for_us(self, link: UdpEndpoint, msg: mavlink2.MAVLink_message, target: int) -> bool:
        if target not in (0, self.cfg.sysid):
            link.stats.not_for_us += 1
            return False
        if not self._allowed_sender(msg):
            link.stats.disallowed_sender += 1
            return False
        return True

    def _allowed_sender(self, msg: mavlink2.MAVLink_message) -> bool:
        """--allow-sysid / --allow-compid: may this sender command the vehicle (and become a link's peer)?"""
        allow, allow_comp = self.cfg.allow_sysids, self.cfg.allow_compids
        return (allow is None or msg.get_srcSystem() in allow) and (
            allow_comp is None or msg.get_srcComponent() in allow_comp)

    def _handle(self, link: UdpEndpoint, msg: mavlink2.MAVLink_message) -> None:
        mid = msg.get_msgId()
        if link is self.main and self._allowed_sender(msg):
            self._heard_wall = time.monotonic()  # the companion is there (lockstep waits for it)
        if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            self.firmware.on_heartbeat(self.t, msg.get_srcSystem())
            return
        if mid in (mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET):
            if not self._for_us(link, msg, msg.target_system):
                return
            sp = self.firmware.decode_setpoint(msg)
            stamp = msg.time_boot_ms if mid == mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET else msg.time_usec // 1000
            if isinstance(sp, str):
                link.stats.rejected_fields += 1
                # a rejected setpoint still answers the step it is stamped for (lockstep stays
                # deterministic), but no other: garbage stamped ahead must not step the vehicle
                if stamp == self._sent_ms:
                    self._step_ready = True
                return
            if stamp >= self._sent_ms:
                self._step_ready = True
            if sp is None:  # well formed, but this firmware does not take it (mode, type_mask)
                link.stats.setpoints_ignored += 1
                return
            self.commander.on_setpoint(self.t, sp)
            return
        if mid in (mavlink2.MAVLINK_MSG_ID_COMMAND_LONG, mavlink2.MAVLINK_MSG_ID_COMMAND_INT):
            if not self._for_us(link, msg, msg.target_system):
                return
            if msg.target_component not in (0, self.cfg.compid):
                link.stats.not_for_us += 1
                return
            result = self._command(link, msg)
            link.send(
                mavlink2.MAVLink_command_ack_message(
                    msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )
            self._flush_events()
            return
        if mid == mavlink2.MAVLINK_MSG_ID_SET_MODE:
            if not self._for_us(link, msg, msg.target_system):
                return
            self.commander.request_mode(self.t, self.firmware.mode_from_set_mode(msg.base_mode, msg.custom_mode),
                                        self._state)
            self._flush_events()
            return
        if mid == mavlink2.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            if self._for_us(link, msg, msg.target_system):
                link.send(mv.ftp_reply(msg))  # no files here: refused at once (a GCS falls back to parameters)
            return
        if mid == mavlink2.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            if self._for_us(link, msg, msg.target_system) and not self.firmware.request_data_stream(
                    msg.req_stream_id, float(msg.req_message_rate), bool(msg.start_stop)):
                link.stats.unsupported += 1
            return
        if mid in (
            mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
            mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
            mavlink2.MAVLINK_MSG_ID_PARAM_SET,
        ):
            if self._for_us(link, msg, msg.target_system):
                self._param(link, msg)
            return
        link.stats.unsupported += 1

    def _flush_events(self) -> None:
        for event in self.commander.events:
            self._broadcast(mv.statustext(event.text, event.severity))
        self.commander.events.clear()
        for event_id, levels, arguments in self.firmware.take_wire_events():  # broadcast, numbered, as PX4's
            self._event_seq = (self._event_seq + 1) & 0xFFFF
            self._broadcast(events.event(event_id, self._event_seq, self.t_ms, levels, arguments))
        self._send_heartbeat_now_if_mode_changed()

    def _send_heartbeat_now_if_mode_changed(self) -> None:
        key = self.firmware.state_key
        if self._hb_key != key:
            self._hb_key = key
            self._send_heartbeat()

    def _command(self, link: UdpEndpoint, msg: mavlink2.MAVLink_message) -> int:
        c = msg.command
        if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(msg.param1) or msg.param1 not in (0.0, 1.0):
                link.stats.rejected_fields += 1
                return RESULT_DENIED
            force = math.isfinite(msg.param2) and int(msg.param2) == FORCE_MAGIC
            return self.commander.request_arm(self.t, msg.param1 == 1.0, force, self._state)
        if c == mavlink2.MAV_CMD_DO_SET_MODE:
            mode = self.firmware.mode_from_command(msg.param1, msg.param2, msg.param3)
            return self.commander.request_mode(self.t, mode, self._state)
        if c == mavlink2.MAV_CMD_NAV_LAND:
            return self.firmware.land(self.t, self._state)
        if c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not mv.finite(msg.param1, msg.param2) or msg.param1 != int(msg.param1):
                link.stats.rejected_fields += 1
                return RESULT_DENIED
            return self.firmware.set_message_interval(int(msg.param1), msg.param2)
        if c in (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = 148 if c == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else msg.param1
            if wanted == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                link.send(mv.autopilot_version(self.cfg.sysid))
                return RESULT_ACCEPTED
            if wanted in mv.STREAMED:
                return RESULT_ACCEPTED  # streamed every step anyway
            return RESULT_DENIED
        link.stats.unsupported += 1
        return RESULT_UNSUPPORTED

    def _param(self, link: UdpEndpoint, msg: mavlink2.MAVLink_message) -> None:
        table = self.params
        n = len(table)
        bytewise = self.firmware.param_bytewise
        mid = msg.get_msgId()
        if mid == mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for i, name in enumerate(table.names()):
                link.send(mv.param_value(name, table[name], n, i, table.get(name).ptype, bytewise))
            return
        name = mv.param_id(msg.param_id)
        if mid == mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            p = table.by_index(msg.param_index) if msg.param_index >= 0 else table.get(name)
            if p is None:
                link.stats.rejected_fields += 1
                return
            link.send(mv.param_value(p.name, p.value, n, table.index(p.name), p.ptype, bytewise))
            return
        p = table.get(name)
        if p is None:
            link.stats.rejected_fields += 1
            return
        ok, why = table.set(name, param_from_wire(float(msg.param_value), p.ptype, bytewise))
        reply = mv.param_value(p.name, p.value, n, table.index(p.name), p.ptype, bytewise)
        if not ok:
            link.stats.rejected_fields += 1
            self.commander.say(f"Param rejected: {why}"[:50], SEV_WARNING)
            self._flush_events()
            link.send(reply)
        else:  # like PX4, a change is announced on every link
            self._broadcast(reply)

    # ------------------------------------------------------------------ summary
    def summary(self) -> SitlSummary:
        wall = time.monotonic() - self._wall_start
        return SitlSummary(
            steps=self.steps,
            sim_time=self.t,
            scenario_time=self.scenario_time,
            wall_time=wall,
            realtime_factor=self.t / wall if wall > 0 else 0.0,
            lockstep_timeouts=self.lockstep_timeouts,
            companion_waits_s=self.companion_waits_s,
            flying_free_steps=self.flying_free_steps,
            telemetry_resent=self.telemetry_resent,
            free_steps=self.free_steps,
            failsafes=self.firmware.failsafe_count,
            touchdown_speed_max=self.plant.touchdown_speed_max,
            links={link.name: link.stats.as_dict() for link in self.links},
            profile={**self.profile, "step_s": self._busy},
            final_mode=self.firmware.mode_label,
            armed=self.commander.armed,
            exit_reason=self._stop_reason or "running",
        )
