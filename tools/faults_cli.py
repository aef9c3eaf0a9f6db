"""``uav-faults``: the fault campaign — every fault class of the reliability contract, flown with
the real processes (uav-sitl, uav-ctl, uav-faultproxy, an intruder) on loopback, with one table:
fault, what was expected, what happened, data lost (log vs sent), pass/fail.

Each case is independent and starts its own processes on free ports; nothing leaves 127.0.0.1
(Zenoh off). ``--only`` picks cases, ``--json`` keeps every measurement, ``--keep`` the files.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from sitl_sim.link import free_udp_port
from tools.processes import stop
from tools.programs import program

LOCKSTEP_S = 30.0  # scenario seconds of the lockstep flights (both games learn by ~22 s)
# A lockstep vehicle waits this long [s] for a setpoint before it free-runs (uav-sitl's default is 0.5): a
# loaded machine can stall a process for over 0.5 s (0.6 s measured), and a flight whose vehicle free-ran
# steps is no longer the clean flight to the last digit (flood and intruder cases compare exactly)
LOCKSTEP_TIMEOUT_S = 2.0


@dataclass
class Outcome:
    """One row of the table."""

    fault: str
    expected: str
    happened: str = ""
    data_lost: str = "-"
    passed: bool = False
    guarded_by: str = ""  # the test that holds the same behaviour in CI (which cannot run the whole campaign)
    wall_s: float = 0.0
    details: dict = field(default_factory=dict)


@dataclass
class Flight:
    """What one flight left behind."""

    code: int
    stderr: list[tuple[float, str]]  # (wall time, line) as uav-ctl printed them
    ctl: dict
    sitl: dict
    proxy: dict | None
    log: dict | None  # frames in the MCAP log: {"raw_in", "raw_out", "summary": bool, "events": [...]}

    @property
    def text(self) -> str:
        return "\n".join(line for _, line in self.stderr)


def _read_log(path: Path) -> dict | None:
    if not path.exists():
        return None
    from mcap.reader import make_reader

    out = {"raw_in": 0, "raw_out": 0, "summary": False, "complete": False, "events": [], "signed_frames": 0}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for _, ch, msg in reader.iter_messages():
                if ch.topic == "/mavlink/raw/in" or ch.topic == "/mavlink/raw/out":
                    out["raw_" + ch.topic.rsplit("/", 1)[1]] += 1
                    out["signed_frames"] += bool(msg.data[0] == 0xFD and msg.data[2] & 0x01)
                elif ch.topic == "/controller/status":
                    event = json.loads(msg.data).get("event")
                    if event:
                        out["events"].append(event)
            out["summary"] = any(m.name == "summary" for m in reader.iter_metadata())
            out["complete"] = reader.get_summary() is not None  # a footer: the file was finished
    except Exception as exc:  # noqa: BLE001 - a log that cannot be read is a finding, not a crash
        out["error"] = f"{type(exc).__name__}: {exc}"
    return out


class Campaign:
    """Runs the cases in ``workdir``; every process it starts is stopped when a case ends."""

    def __init__(self, workdir: Path, say: Callable[[str], None]) -> None:
        self.dir, self.say = workdir, say
        self._clean: dict[str, dict] = {}

    # ------------------------------------------------------------------ one flight
    def fly(self, name: str, *, duration: float = LOCKSTEP_S, lockstep: bool = True, controller: str = "r3f2-irl",
            model: str = "paper", scenario: str = "paper", proxy: list[str] | None = None,
            ctl_extra: list[str] | None = None, sitl_extra: list[str] | None = None, key: Path | None = None,
            during: Callable[[dict], None] | None = None, sender: Callable[[int, int], object] | None = None,
            timeout: float = 180.0) -> Flight:
        """Fly one flight; ``during(ctx)`` runs while uav-ctl flies (e.g. to kill a process);
        ``sender(vehicle_port, companion_port)`` makes a hostile sender (tools.intruder) that runs
        as long as uav-ctl does."""
        vport, cport = free_udp_port(), free_udp_port()
        remote, procs = cport, {}
        signing = ["--signing-key", str(key)] if key else []
        pjson, sjson, cjson = (self.dir / f"{name}_{k}.json" for k in ("proxy", "sitl", "ctl"))
        log = self.dir / f"{name}.mcap"
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(0.05)
        hostile = None
        try:
            if proxy is not None:
                up, down = free_udp_port(), free_udp_port()
                procs["proxy"] = subprocess.Popen(
                    [*program("uav-faultproxy"), "--up", str(up), "--down", str(down), "--vehicle", str(vport),
                     "--companion", str(cport), "--seed", "7", "--json", str(pjson), *proxy],
                    stderr=subprocess.DEVNULL)
                remote = up
            procs["sitl"] = subprocess.Popen(
                [*program("uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{remote}", "--model", model,
                 "--scenario", scenario, "--quiet", "--summary-json", str(sjson), "--gcs",
                 f"127.0.0.1:{gcs.getsockname()[1]}",
                 *(["--lockstep", "--lockstep-timeout", f"{LOCKSTEP_TIMEOUT_S:g}"] if lockstep else []), *signing,
                 *(sitl_extra or [])])
            procs["ctl"] = subprocess.Popen(
                [*program("uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", f"{duration:g}",
                 "--controller", controller, "--no-zenoh", "--log", str(log), "--json", str(cjson), *signing,
                 *(ctl_extra or [])], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
            lines: list[tuple[float, str]] = []
            reader = threading.Thread(target=lambda: lines.extend(
                (time.monotonic(), ln.rstrip()) for ln in procs["ctl"].stderr), daemon=True)
            reader.start()
            ctx = {"procs": procs, "gcs": gcs, "vport": vport, "cport": cport, "lines": lines}
            if sender is not None:
                hostile = sender(vport, cport)
                hostile.start()
            if during is not None:
                during(ctx)
            try:
                code = procs["ctl"].wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                procs["ctl"].kill()
                code = procs["ctl"].wait()
            reader.join(5)
        finally:
            if hostile is not None:
                hostile.close()
            stop(*procs.values())
            gcs.close()
        load = lambda p: json.loads(p.read_text()) if p.exists() and p.stat().st_size else {}  # noqa: E731
        return Flight(code, lines, load(cjson), load(sjson), load(pjson) if proxy is not None else None, _read_log(log))

    def clean(self, kind: str) -> dict:
        """The same flight on a clean link (cached): 'lockstep' (r3f2-irl) or 'realtime' (gare-hinf, 20 s)."""
        if kind not in self._clean:
            f = self.fly(f"clean-{kind}") if kind == "lockstep" else self.fly(
                "clean-realtime", duration=20.0, lockstep=False, controller="gare-hinf")
            if f.code != 0 or "J1" not in f.ctl:
                raise RuntimeError(f"the clean {kind} flight failed (exit {f.code}): {f.text[-300:]}")
            self._clean[kind] = f.ctl
        return self._clean[kind]

    # ------------------------------------------------------------------ helpers for rows
    @staticmethod
    def lost(f: Flight) -> str:
        """Frames the companion handled vs frames its log holds, and what the fault proxy dropped."""
        parts = []
        link = f.ctl.get("link", {})
        if f.log is not None and link:
            din = link.get("accepted", 0) - f.log["raw_in"]
            dout = link.get("frames_sent", 0) - f.log["raw_out"]
            parts.append(f"log {max(din, 0)}/{link.get('accepted', 0)} in, {max(dout, 0)}/{link.get('frames_sent', 0)} out")
        elif f.log is None:
            parts.append("no log")
        if f.proxy:
            dropped = sum(f.proxy[d]["lost"] + f.proxy[d]["blacked_out"] for d in ("up", "down"))
            sent = sum(f.proxy[d]["received"] for d in ("up", "down"))
            parts.append(f"link {dropped}/{sent} datagrams dropped by the fault")
        return "; ".join(parts) or "-"

    @staticmethod
    def log_complete(f: Flight) -> bool:
        link = f.ctl.get("link", {})
        return (f.log is not None and f.log["summary"] and "error" not in f.log
                and f.log["raw_in"] == link.get("accepted") and f.log["raw_out"] == link.get("frames_sent"))

    @staticmethod
    def as_clean(f: Flight, base: dict) -> tuple[bool, str]:
        """Whether ``f`` flew exactly as the clean lockstep flight ``base`` (J1, J2, ticks equal to the last
        digit, offboard never resumed), and the words for the table. Lockstep flights are deterministic:
        two clean ones agree in every digit, so one hostile frame applied shows here (it moved J1 by 2e-6
        to 4e-4, measured)."""
        keys = ("J1", "J2", "ticks")
        got, want = tuple(f.ctl.get(k) for k in keys), tuple(base.get(k) for k in keys)
        resumed = f.ctl.get("resumed", 1)
        if got == want and resumed == 0:
            return True, "J1, J2 and ticks equal to the clean flight's"
        return False, (f"NOT the clean flight: J1 {got[0]} vs {want[0]}, J2 {got[1]} vs {want[1]}, ticks {got[2]} vs "
                       f"{want[2]}, resumed {resumed}x")

    @staticmethod
    def learned(f: Flight, game: str) -> bool:
        g = f.ctl.get(game, {})
        return g.get("status") == "learned" and g.get("error_vs_nominal", {}).get("K", 1.0) < 0.02  # nominal plant

    # ------------------------------------------------------------------ the cases
    def case_clean(self) -> Outcome:
        o = Outcome("none (lockstep baseline)", "completes; both games learn the GARE gain; log complete")
        f = self.fly("baseline")
        ok = f.code == 0 and self.learned(f, "position") and self.learned(f, "attitude") and self.log_complete(f)
        self._clean.setdefault("lockstep", f.ctl)
        o.happened = (f"exit {f.code}; J1 {f.ctl.get('J1', float('nan')):.3f}; learned "
                      f"{[f.ctl.get(g, {}).get('status') for g in ('position', 'attitude')]}")
        return self._done(o, f, ok)

    def case_lossy_link(self) -> Outcome:
        o = Outcome("10 % loss, 20 ± 10 ms delay both ways, 50 garbage datagrams/s (real time)",
                    "completes; RMS position error after 10 s within 25 % of the clean link's; never resumed")
        base = self.clean("realtime")
        f = self.fly("lossy", duration=20.0, lockstep=False, controller="gare-hinf",
                     proxy=["--both-loss", "0.1", "--both-delay", "0.02", "--both-jitter", "0.01", "--garbage-rate", "50"])
        # J1 over a short flight is ~95 % its first 3 s: the error after the transient is what a fault moves
        ratio = f.ctl.get("rms_pos_after_10s", float("inf")) / base["rms_pos_after_10s"]
        ok = (f.code == 0 and f.ctl.get("exit_reason") == "duration reached" and ratio <= 1.25
              and f.ctl.get("resumed", 1) == 0)
        o.happened = (f"exit {f.code}; RMS > 10 s {f.ctl.get('rms_pos_after_10s', float('nan')):.4f} m = {ratio:.2f} x "
                      f"clean {base['rms_pos_after_10s']:.4f} m")
        return self._done(o, f, ok)

    def case_blackout(self) -> Outcome:
        o = Outcome("2-s blackout both ways at t = 9 s (real time)",
                    "vehicle fails safe; companion holds a safe command, resumes offboard, finishes")
        f = self.fly("blackout", duration=16.0, lockstep=False, controller="gare-hinf", proxy=["--both-blackout", "9+2"])
        fs, res = f.sitl.get("failsafes", 0), f.ctl.get("resumed", 0)
        ok = f.code == 0 and fs >= 1 and res >= 1 and f.ctl.get("telemetry_timeouts", 0) >= 1
        o.happened = (f"exit {f.code}; vehicle failsafes {fs}; companion telemetry time-outs "
                      f"{f.ctl.get('telemetry_timeouts', 0)}, resumed {res}x; {f.ctl.get('exit_reason', '?')}")
        return self._done(o, f, ok)

    def case_kill_companion(self) -> Outcome:
        o = Outcome("SIGKILL uav-ctl in flight (rigid model, hover; COM_OBL_RC_ACT 4: land on offboard loss)",
                    "failsafe within COM_OF_LOSS_T + 0.2 s; lands < 1 m/s; disarms; log still finished")
        seen: dict[str, float] = {}

        def kill(ctx: dict) -> None:
            time.sleep(7.0)
            os.kill(ctx["procs"]["ctl"].pid, signal.SIGKILL)
            seen["killed"] = time.monotonic()
            mav = mavlink2.MAVLink(None)
            mav.robust_parsing = True
            end = time.monotonic() + 20
            while time.monotonic() < end and "disarmed" not in seen:
                try:
                    data, _ = ctx["gcs"].recvfrom(65535)
                except socket.timeout:
                    continue
                for msg in mav.parse_buffer(data) or []:
                    if msg.get_type() == "STATUSTEXT":
                        if "Failsafe: offboard lost" in msg.text:
                            seen.setdefault("failsafe", time.monotonic())
                        if "Disarmed after landing" in msg.text:
                            seen["disarmed"] = time.monotonic()

        f = self.fly("kill-ctl", duration=60.0, lockstep=False, controller="gare-hinf", model="rigid",
                     scenario="hover", ctl_extra=["--reference", "hover"], during=kill,
                     sitl_extra=["--param", "COM_OBL_RC_ACT=4"])  # land when offboard is lost (PX4: position mode)
        after = seen.get("failsafe", float("inf")) - seen.get("killed", 0.0)
        touchdown = f.sitl.get("touchdown_speed_max", float("inf"))
        ok = after <= 1.0 + 0.2 + 0.1 and "disarmed" in seen and 0.0 < touchdown < 1.0
        o.happened = (f"failsafe {after:.2f} s after the kill (COM_OF_LOSS_T 1.0 s; +0.1 s GCS poll); touchdown "
                      f"{touchdown:.2f} m/s; {'disarmed' if 'disarmed' in seen else 'NOT disarmed'}")
        lg = f.log or {}
        o.data_lost = (f"log finished by its writer after the kill: {lg.get('raw_in', 0)} frames in, "
                       f"{lg.get('raw_out', 0)} out" if lg.get("complete") else "log NOT finished")
        return self._done(o, f, ok and bool(lg.get("complete")), lost=False)

    def case_kill_sitl(self) -> Outcome:
        o = Outcome("SIGKILL uav-sitl in flight", "reported within ~1 s; log closed with its summary; exit 1")
        seen: dict[str, float] = {}

        def kill(ctx: dict) -> None:
            time.sleep(6.0)
            os.kill(ctx["procs"]["sitl"].pid, signal.SIGKILL)
            seen["killed"] = time.monotonic()

        f = self.fly("kill-sitl", duration=60.0, lockstep=False, controller="gare-hinf",
                     ctl_extra=["--vehicle-timeout", "2"], during=kill)
        reported = next((t for t, ln in f.stderr if "nothing from the vehicle for 1 s" in ln), float("inf"))
        after = reported - seen.get("killed", 0.0)
        ok = f.code == 1 and after <= 1.0 + 0.3 and f.log is not None and f.log["summary"]
        o.happened = (f"reported {after:.2f} s after the kill; exit {f.code}; log "
                      f"{'closed with summary' if f.log and f.log['summary'] else 'NOT closed'}")
        return self._done(o, f, ok)

    def case_nan_telemetry(self) -> Outcome:
        o = Outcome("NaN/Inf in 3 % of telemetry datagrams (valid CRC)",
                    "refused at the boundary, never applied; both games still learn")
        f = self.fly("nan", proxy=["--up-nan", "0.03"])
        dropped = f.ctl.get("telemetry_dropped", 0)
        ok = (f.code == 0 and dropped > 0 and f.ctl.get("unsafe_outputs", 1) == 0 and self.learned(f, "position")
              and self.learned(f, "attitude") and f.sitl.get("links", {}).get("offboard", {}).get("rejected_fields") == 0)
        o.happened = (f"exit {f.code}; {f.proxy['up']['nan_injected'] if f.proxy else 0} poisoned, {dropped} samples "
                      f"refused; learned {[f.ctl.get(g, {}).get('status') for g in ('position', 'attitude')]}")
        return self._done(o, f, ok)

    def case_bad_gain(self) -> Outcome:
        o = Outcome("learned attitude gain sign-flipped after validation (injected)",
                    "monitor restores the behaviour gain within 2 s, says why (log); flight goes on")
        f = self.fly("bad-gain", ctl_extra=["--inject-gain-fault", "attitude:-1"])
        ev = f.ctl.get("learner_events", [])
        t_in = next((e["t"] for e in ev if "fault injected" in e["event"]), None)
        t_rev = next((e["t"] for e in ev if e["event"].startswith("attitude: learned policy misbehaved")), None)
        in_log = f.log is not None and any("misbehaved" in e for e in f.log["events"])
        ok = (f.code == 0 and t_in is not None and t_rev is not None and t_rev - t_in < 2.0 and in_log
              and f.ctl.get("exit_reason") == "duration reached")
        o.happened = (f"exit {f.code}; injected at {t_in} s, reverted at {t_rev} s; "
                      f"{'reason in the log' if in_log else 'NOT in the log'}")
        return self._done(o, f, ok)

    def case_no_excitation(self) -> Outcome:
        o = Outcome("no exploration (rank-deficient data)", "behaviour policy kept; the status says why")
        f = self.fly("no-excitation", duration=23.0, ctl_extra=["--explore-scale", "0"])
        st = [f.ctl.get(g, {}).get("status") for g in ("position", "attitude")]
        ok = f.code == 0 and st == ["collecting", "collecting"] and "excitation" in json.dumps(f.ctl)
        o.happened = f"exit {f.code}; learners {st}"
        return self._done(o, f, ok)

    def case_flood(self) -> Outcome:
        o = Outcome("flood at both ports: random bytes, mutated frames, NaN frames (500/s)",
                    "nothing applied, all counted; J1, J2 and ticks equal to the clean flight's")
        from tools.intruder import Flooder

        floods: list = []

        def flooder(vport: int, cport: int):  # noqa: ANN202
            floods.append(Flooder([vport, cport], rate=500.0, seed=1))
            return floods[-1]

        base = self.clean("lockstep")
        f = self.fly("flood", sender=flooder)
        same, flown = self.as_clean(f, base)
        v, c = f.sitl.get("links", {}).get("offboard", {}), f.ctl.get("link", {})
        counted_v = v.get("garbage_bytes", 0) > 0 and v.get("rejected_fields", 0) > 0
        counted_c = c.get("garbage_bytes", 0) > 0 and c.get("foreign", 0) > 0
        ok = f.code == 0 and same and counted_v and counted_c
        o.happened = (f"exit {f.code}; {floods[0].sent if floods else 0} datagrams; {flown}; vehicle: "
                      f"{v.get('rejected_fields', 0)} rejected fields, {v.get('bad_crc', 0)} bad CRC; companion: "
                      f"{c.get('foreign', 0)} foreign, {c.get('bad_crc', 0)} bad CRC")
        return self._done(o, f, ok)

    def case_signed_intruder(self) -> Outcome:
        o = Outcome("signing on; intruder: unsigned and wrong-key disarm/zero-thrust/HOLD + 5 % replays",
                    "all refused and counted by both; J1, J2 and ticks equal to the clean flight's; log unsigned")
        from bridge.framing import make_mav
        from tools.intruder import Intruder

        key = self.dir / "signing.key"
        key.write_bytes(os.urandom(32))
        wrong = os.urandom(32)

        codecs = [(make_mav(245, 191), make_mav(1, 1)), (make_mav(245, 191, wrong), make_mav(1, 1, wrong))]
        base = self.clean("lockstep")
        f = self.fly("signed", key=key, proxy=["--both-replay", "0.05"],
                     sender=lambda vport, cport: Intruder(vport, cport, codecs))
        same, flown = self.as_clean(f, base)
        v, c = f.sitl.get("links", {}).get("offboard", {}), f.ctl.get("link", {})
        refused = all(s.get("unsigned", 0) > 0 and s.get("replayed", 0) > 0 and
                      s.get("bad_signature", 0) > s.get("unsigned", 0) + s.get("replayed", 0) for s in (v, c))
        ok = (f.code == 0 and same and refused and f.sitl.get("failsafes") == 0
              and f.log is not None and f.log["signed_frames"] == 0)
        o.happened = (f"exit {f.code}; {flown}; vehicle refused {v.get('unsigned', 0)} unsigned, "
                      f"{v.get('replayed', 0)} replayed, {v.get('bad_signature', 0) - v.get('unsigned', 0) - v.get('replayed', 0)}"
                      f" wrong key; companion {c.get('unsigned', 0)} / {c.get('replayed', 0)} / "
                      f"{c.get('bad_signature', 0) - c.get('unsigned', 0) - c.get('replayed', 0)}")
        return self._done(o, f, ok)

    def case_foreign_ids(self) -> Outcome:
        o = Outcome("unsigned disarm/zero-thrust/HOLD from sysid 7 and from (245, comp 1)",
                    "ignored by the vehicle (--allow-sysid 245 --allow-compid 191), counted; J1, J2 and ticks equal "
                    "to the clean flight's")
        from bridge.framing import make_mav
        from tools.intruder import Intruder

        codecs = [(make_mav(7, 191), make_mav(1, 1)), (make_mav(245, 1), make_mav(1, 1))]
        base = self.clean("lockstep")
        f = self.fly("foreign-ids", sitl_extra=["--allow-sysid", "245", "--allow-compid", "191"],
                     sender=lambda vport, cport: Intruder(vport, None, codecs))
        same, flown = self.as_clean(f, base)
        n = f.sitl.get("links", {}).get("offboard", {}).get("disallowed_sender", 0)
        ok = f.code == 0 and same and n > 0 and f.sitl.get("failsafes") == 0
        o.happened = f"exit {f.code}; {n} frames from other ids ignored; {flown}"
        return self._done(o, f, ok)

    def case_bad_input(self) -> Outcome:
        o = Outcome("bad files and options: corrupt vehicle file, malformed trajectory, truncated and foreign "
                    "MCAP, port in use", "one clear error line each, exit != 0, no traceback")
        checks = self._bad_input_checks()
        failed = [name for name, ok, _ in checks if not ok]
        o.happened = f"{len(checks) - len(failed)}/{len(checks)} clear" + (f"; unclear: {', '.join(failed)}" if failed else "")
        o.details = {name: line for name, _, line in checks}
        o.passed = not failed
        return o

    def _bad_input_checks(self) -> list[tuple[str, bool, str]]:
        d = self.dir / "bad-input"
        d.mkdir(exist_ok=True)
        (d / "corrupt.toml").write_bytes(b"\x00\xffmass = [ not toml")
        (d / "traj.csv").write_text("t,x,y,z\n0,0,0,1\n1,abc,0,1\n")
        (d / "foreign.mcap").write_bytes(self._foreign_mcap())
        src = self.dir / "baseline.mcap"
        if src.exists():
            (d / "truncated.mcap").write_bytes(src.read_bytes()[: src.stat().st_size // 2])
        else:
            (d / "truncated.mcap").write_bytes(b"\x89MCAP0\r\n" + os.urandom(500))
        busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        cases = [
            ("corrupt vehicle file", [*program("uav-sitl"), "--vehicle", str(d / "corrupt.toml"), "--local", "127.0.0.1:0"]),
            ("malformed trajectory", [*program("uav-ctl"), "--reference", str(d / "traj.csv"), "--connect",
                                      "udpin:127.0.0.1:0", "--no-zenoh"]),
            ("truncated MCAP", [*program("uav-replay"), "info", str(d / "truncated.mcap")]),
            ("foreign MCAP", [*program("uav-replay"), "relearn", str(d / "foreign.mcap")]),
            ("SITL port in use", [*program("uav-sitl"), "--local", f"127.0.0.1:{port}", "--remote", "127.0.0.1:9"]),
            ("companion port in use", [*program("uav-ctl"), "--connect", f"udpin:127.0.0.1:{port}", "--no-zenoh"]),
        ]
        out = []
        try:
            for name, cmd in cases:
                try:
                    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
                except subprocess.TimeoutExpired:
                    out.append((name, False, "did not exit within 60 s"))
                    continue
                lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
                last = lines[-1] if lines else ""
                ok = r.returncode != 0 and "Traceback" not in r.stderr and "error" in last.lower()
                out.append((name, ok, f"exit {r.returncode}: {last}"))
        finally:
            busy.close()
        return out

    @staticmethod
    def _foreign_mcap() -> bytes:
        import io

        from mcap.writer import Writer

        buf = io.BytesIO()
        w = Writer(buf)
        w.start("other", "not ours")
        ch = w.register_channel("/camera/image", "raw", 0)
        w.add_message(ch, 0, b"\x00" * 64, 0, 0)
        w.finish()
        return buf.getvalue()

    def _done(self, o: Outcome, f: Flight, ok: bool, lost: bool = True) -> Outcome:
        if lost:
            o.data_lost = self.lost(f)
            if f.log is not None and not self.log_complete(f) and o.fault != "SIGKILL uav-sitl in flight":
                o.data_lost += " (log INCOMPLETE)"
        o.passed = bool(ok)
        o.details = {"ctl": f.ctl, "sitl": f.sitl, "proxy": f.proxy, "log": f.log, "exit": f.code,
                     "stderr_tail": [ln for _, ln in f.stderr[-12:]]}
        return o


#: case -> the tests that check the same behaviour on every `make test` (the campaign runs by hand)
GUARDED_BY: dict[str, str] = {
    "clean": "tests/bridge/test_fly.py",
    "lossy-link": "tests/tools/test_link_faults.py",
    "blackout": "tests/tools/test_link_faults.py",
    "kill-companion": "tests/tools/test_process_faults.py",
    "kill-sitl": "tests/tools/test_process_faults.py",
    "nan-telemetry": "tests/bridge/test_learner_faults_live.py",
    "bad-gain": "tests/bridge/test_learner_faults_live.py, tests/controller/learning/test_learner_faults.py",
    "no-excitation": "tests/controller/test_flight_learning.py",
    "flood": "tests/tools/test_flood.py",
    "signed-intruder": "tests/bridge/test_signing_live.py",
    "foreign-ids": "tests/bridge/test_signing_live.py, tests/tools/test_fault_campaign.py",
    "bad-input": "tests/tools/test_fault_campaign.py",
}

CASES: dict[str, str] = {  # name -> method, in the order of the table
    "clean": "case_clean",
    "lossy-link": "case_lossy_link",
    "blackout": "case_blackout",
    "kill-companion": "case_kill_companion",
    "kill-sitl": "case_kill_sitl",
    "nan-telemetry": "case_nan_telemetry",
    "bad-gain": "case_bad_gain",
    "no-excitation": "case_no_excitation",
    "flood": "case_flood",
    "signed-intruder": "case_signed_intruder",
    "foreign-ids": "case_foreign_ids",
    "bad-input": "case_bad_input",
}


def table(rows: list[Outcome]) -> str:
    """A Markdown table (it pastes into README as it is)."""
    out = ["| fault | expected | happened | data lost | result | in `make test` |", "|---|---|---|---|---|---|"]
    for r in rows:
        tests = ", ".join(f"`{t.strip().removeprefix('tests/')}`" for t in r.guarded_by.split(",") if t.strip()) or "-"
        out.append(f"| {r.fault} | {r.expected} | {r.happened} | {r.data_lost} | {'PASS' if r.passed else 'FAIL'} "
                   f"| {tests} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-faults", description=__doc__.splitlines()[0])
    p.add_argument("--only", metavar="NAME[,NAME]", help=f"run these cases only: {', '.join(CASES)}")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.add_argument("--json", metavar="FILE", help="write every row with its measurements here")
    p.add_argument("--workdir", metavar="DIR", help="keep logs and summaries here (default: a temporary directory)")
    p.add_argument("--keep", action="store_true", help="keep the temporary directory")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.list:
        print("\n".join(CASES))
        return 0
    names = list(CASES) if not args.only else [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in CASES]
    if unknown:
        print(f"uav-faults: error: unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}", file=sys.stderr)
        return 2
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="uav-faults-"))
    workdir.mkdir(parents=True, exist_ok=True)
    say = (lambda s: None) if args.quiet else (lambda s: print(f"uav-faults: {s}", file=sys.stderr, flush=True))
    camp = Campaign(workdir, say)
    rows: list[Outcome] = []
    try:
        for i, name in enumerate(names, 1):
            say(f"[{i}/{len(names)}] {name} ...")
            t0 = time.monotonic()
            try:
                row = getattr(camp, CASES[name])()
            except Exception as exc:  # noqa: BLE001 - one broken case must not hide the others
                row = Outcome(name, "-", f"campaign error: {type(exc).__name__}: {exc}")
            row.wall_s = time.monotonic() - t0
            row.guarded_by = GUARDED_BY.get(name, "")
            rows.append(row)
            say(f"[{i}/{len(names)}] {name}: {'PASS' if row.passed else 'FAIL'} ({row.wall_s:.1f} s) - {row.happened}")
    except KeyboardInterrupt:
        say("interrupted; the table has the cases run so far")
    finally:
        if args.json:
            Path(args.json).write_text(json.dumps([asdict(r) for r in rows], indent=1, default=str))
        if not args.workdir and not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)
        elif not args.quiet:
            say(f"files kept in {workdir}")
    print(table(rows))
    return 0 if rows and all(r.passed for r in rows) and len(rows) == len(names) else 1


if __name__ == "__main__":
    raise SystemExit(main())
