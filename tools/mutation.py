"""The mutation pass: each guarded behaviour broken on purpose, in a copy of the source, and the tests
that should notice run against it. A mutation the tests do not catch is a check that cannot fail.

Each :class:`Mutation` replaces one exact piece of text (it must occur exactly once, so the catalogue
cannot silently stop applying when the code changes) and names the tests that guard the behaviour.
The copy is the working tree's tracked files; it runs with ``PYTHONPATH`` set to it, so the tests and
the ``uav-*`` processes they start import the mutated code (the editable install's finder comes after
``PYTHONPATH``). Nothing here changes the repository.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class MutationError(ValueError):
    """A mutation that does not apply to the source as it is (its text moved or occurs twice)."""


@dataclass(frozen=True)
class Mutation:
    """One behaviour broken on purpose: ``old`` -> ``new`` in ``path``; ``tests`` should fail."""

    name: str  # short id, for --only
    breaks: str  # the behaviour broken, in words
    path: str  # relative to the repository root
    old: str
    new: str
    tests: tuple[str, ...]  # pytest node ids (files or file::test) expected to catch it

    def mutated(self, root: Path = ROOT) -> str:
        """The file's text with the mutation (raises MutationError if ``old`` is not there exactly once)."""
        f = root / self.path
        text = f.read_text() if f.is_file() else ""
        n = text.count(self.old)
        if n != 1 or self.old == self.new:
            raise MutationError(f"mutation {self.name}: its text occurs {n} times in {self.path} (must be once, "
                                "and change something); update tools/mutation.py to the code as it is")
        return text.replace(self.old, self.new)

    def apply(self, root: Path) -> None:
        """Write the mutated file under ``root``."""
        (root / self.path).write_text(self.mutated(root))


@dataclass
class Result:
    """What the tests did against one mutation."""

    name: str
    breaks: str
    path: str
    tests: tuple[str, ...]
    verdict: str  # 'caught' (a test failed), 'survived' (all passed), 'error' (tests did not run), 'timeout'
    failed: list[str] = field(default_factory=list)  # the tests that failed
    wall_s: float = 0.0
    tail: str = ""  # the end of pytest's output, where it was not 'caught'


# The catalogue. Each entry breaks one behaviour a test is meant to hold; the tests named are the ones
# that hold it (most of them fast). Keep ``old`` short but unique.
MUTATIONS: tuple[Mutation, ...] = (
    Mutation("nan-output", "a non-finite controller output is sent instead of the level hover command",
             "bridge/companion.py",
             "if not (math.isfinite(out.thrust) and all(map(math.isfinite, out.attitude_ref))",
             "if False and not (math.isfinite(out.thrust) and all(map(math.isfinite, out.attitude_ref))",
             ("tests/bridge/test_companion_safety.py",)),
    Mutation("nan-telemetry", "the companion uses telemetry with NaN fields",
             "bridge/companion.py",
             "if not all(map(math.isfinite, values)) or any(",
             "if False and not all(map(math.isfinite, values)) or any(",
             ("tests/bridge/test_fuzz_companion.py",)),
    Mutation("stale-hold", "stale telemetry holds a tilted command instead of a level one",
             "bridge/companion.py",
             "self._neutral(self._last_tick_ms, np.array([0.0, 0.0, euler[2]]))",
             "self._neutral(self._last_tick_ms, np.array([0.05, 0.0, euler[2]]))",
             ("tests/bridge/test_companion_safety.py",)),
    Mutation("ack-grace", "a refusal of the pending command is taken at once, even if its acceptance follows",
             "bridge/companion.py",
             "self._refused = (msg.command, msg.result, time.monotonic())",
             "self._on_ack(msg.command, msg.result)",
             ("tests/bridge/test_arming.py",)),
    Mutation("foreign-address", "the companion takes the vehicle's ids from another address (a spoofer)",
             "bridge/link.py",
             "if msg.get_srcSystem() != v.sysid or (addr is not None and addr != v.address):",
             "if msg.get_srcSystem() != v.sysid:",
             ("tests/bridge/test_fuzz_companion.py::test_the_link_returns_only_the_locked_vehicle_and_counts_"
              "everything_else",)),
    Mutation("accepted-count", "the link's count of accepted frames is off by one per frame",
             "bridge/link.py",
             "            out.append(msg)\n            self.stats.accepted += 1\n",
             "            out.append(msg)\n            self.stats.accepted += 2\n",
             ("tests/bridge/test_fuzz_companion.py::test_the_link_returns_only_the_locked_vehicle_and_counts_"
              "everything_else", "tests/bridge/test_logs.py")),
    Mutation("log-drop", "the flight log drops one record of each channel (its 50th)",
             "bridge/mcap_log.py",
             "        self._pending.append((cid, now, data, now, seq))",
             "        if seq != 50:\n"
             "            self._pending.append((cid, now, data, now, seq))",
             ("tests/bridge/test_logs.py",)),
    Mutation("replay", "a replayed signed frame is accepted",
             "bridge/framing.py",
             "        if last is not None and timestamp <= last:",
             "        if last is not None and timestamp < last:",
             ("tests/bridge/test_signing.py",)),
    Mutation("ned-enu", "NED -> ENU keeps x and y instead of swapping them",
             "controller/frames.py",
             "        return np.array([v[1], v[0], -v[2]])",
             "        return np.array([v[0], v[1], -v[2]])",
             ("tests/controller/test_frames.py",)),
    Mutation("watch-off", "the in-flight watch never gives a learned gain up",
             "controller/gain_monitor.py",
             "        if ratio > self.cfg.factor:",
             "        if False:",
             ("tests/controller/learning/test_learner_faults.py",)),
    Mutation("watch-baseline", "the watch's baseline keeps the opening transient (28x too loose)",
             "controller/gain_monitor.py",
             "                    if self._ticks * self.dt > self.cfg.settle:",
             "                    if True:",
             ("tests/controller/learning/test_learner_faults.py",)),
    Mutation("unstable-accepted", "validation accepts weights whose closed loop is unstable",
             "controller/learning/learner.py",
             "    if np.max(poles.real) >= 0:",
             "    if False:",
             ("tests/controller/learning/test_learner_faults.py::test_validation_refuses_each_kind_of_bad_weights_with_its_"
              "reason",)),
    Mutation("r3f2-forgetting", "R3F2 ignores its forgetting factor in the covariance update",
             "controller/learning/solvers.py",
             "            P[i, j] = (P[i, j] - a * Pr[j] / sigma) / rho",
             "            P[i, j] = P[i, j] - a * Pr[j] / sigma",
             ("tests/controller/learning/test_learning.py",)),
    Mutation("gare-L", "the GARE's disturbance gain L is half what it should be",
             "controller/gare.py",
             "    L = game.G.T @ P / c.eta2",
             "    L = 0.5 * game.G.T @ P / c.eta2",
             ("tests/controller/learning/test_learning.py",)),
    Mutation("model-leak", "the model-free learner's game depends on the vehicle file (its η² scaled by G)",
             "controller/tracking.py",
             "ModelFreeLearner(g.name, g.costs, k, game_learner_config(lc, g.name),",
             "ModelFreeLearner(g.name, __import__('dataclasses').replace(g.costs, eta2=g.costs.eta2 * float(abs(g.G).max())), "
             "k, game_learner_config(lc, g.name),",
             ("tests/controller/test_flight_model_free.py::test_a_wildly_wrong_vehicle_file_changes_nothing_the_learner_"
              "sees",)),
    Mutation("relearn-verdict", "uav-replay relearn calls any relearned history identical to the flight's",
             "tools/replay_cli.py",
             'rep["identical_to_flight"] = len(hist) == len(flown[name]) and all(',
             'rep["identical_to_flight"] = True or len(hist) == len(flown[name]) and all(',
             ("tests/bridge/test_logs.py",)),
    Mutation("ardupilot-thrust", "the ArduPilot personality ignores GUID_OPTIONS bit 3 (thrust always a climb rate)",
             "sitl_sim/firmware/ardupilot.py",
             'use_thrust = bool(int(self.params["GUID_OPTIONS"]) & THRUST_AS_THRUST)',
             "use_thrust = False",
             ("tests/sitl_sim/test_firmware_ardupilot.py", "tests/bridge/test_ardupilot_personality.py")),
    Mutation("ardupilot-unasked", "the ArduPilot personality streams its telemetry unasked, as PX4 does",
             "sitl_sim/firmware/ardupilot.py",
             "self.streams = Streams({m: None for m in wanted}",
             "self.streams = Streams({m: 0.0 for m in wanted}",
             ("tests/sitl_sim/test_firmware_ardupilot.py::test_heartbeat_is_arducopters_and_nothing_else_comes_unasked",
              "tests/tools/test_conformance.py")),
    Mutation("ardupilot-fence-bit", "the ArduPilot personality leaves the geofence bit out of SYS_STATUS's health",
             "sitl_sim/firmware/ardupilot.py",
             "                                     fence_health=True))",
             "                                     fence_health=False))",
             ("tests/tools/test_mavproxy_gcs.py",)),
    Mutation("ftp-unanswered", "the vehicle leaves MAVLink FTP requests unanswered (a GCS waits for a time-out)",
             "sitl_sim/server.py",
             "                link.send(mv.ftp_reply(msg))",
             "                pass",
             ("tests/tools/test_mavproxy_gcs.py",)),
    Mutation("vehicle-nan-thrust", "the vehicle applies a setpoint with a NaN thrust",
             "sitl_sim/mavlink_vehicle.py",
             "        if not finite(msg.thrust) or not 0.0 <= msg.thrust <= 1.0:",
             "        if finite(msg.thrust) and not 0.0 <= msg.thrust <= 1.0:",
             ("tests/sitl_sim/test_fuzz_vehicle.py",)),
    Mutation("allow-sysid", "the vehicle takes commands from any system id despite --allow-sysid",
             "sitl_sim/server.py",
             "        return (allow is None or msg.get_srcSystem() in allow) and (",
             "        return (True or msg.get_srcSystem() in allow) and (",
             ("tests/sitl_sim/test_fuzz_vehicle.py", "tests/sitl_sim/test_server.py")),
    Mutation("garbage-steps", "a rejected setpoint stamped ahead steps the lockstep vehicle",
             "sitl_sim/server.py",
             "                if stamp == self._sent_ms:",
             "                if stamp >= self._sent_ms:",
             ("tests/tools/test_flood.py", "tests/sitl_sim/test_fuzz_vehicle.py")),
    Mutation("offboard-loss", "the vehicle never fails safe when the setpoints stop",
             "sitl_sim/firmware/px4.py",
             "        if self.armed and self.mode is FlightMode.OFFBOARD and t - self._last_sp_time > self.params[\"COM_OF_LOSS_T\"]:",
             "        if False:",
             ("tests/sitl_sim/test_server.py",)),
    Mutation("silent-report", "the companion reports a silent vehicle after 3 s instead of 1 s",
             "bridge/companion.py",
             "    vehicle_silent_report: float = 1.0",
             "    vehicle_silent_report: float = 3.0",
             ("tests/tools/test_process_faults.py::test_killing_the_vehicle_is_reported_within_a_second",)),
    Mutation("iv-no-instruments", "the 'iv' estimator's instruments are the measured rows themselves (least squares again)",
             "controller/learning/model_free_learner.py",
             "        Z = self.layout.rows(self.instruments(n), K, L, self.costs, None)[0]",
             "        Z = Xi",
             ("tests/controller/learning/test_model_free.py::"
              "test_instrumental_variables_are_less_biased_by_slow_estimator_noise_than_least_squares",)),
    Mutation("iv-bridge-one-entry", "a bridged lost sample gives the instruments' record one entry instead of one per period",
             "controller/learning/model_free_learner.py",
             "                for q, ref_q in enumerate(halves):",
             "                for q, ref_q in enumerate(halves[:1]):",
             ("tests/controller/learning/test_model_free.py::test_with_bridge_lost_a_lost_sample_no_longer_drops_the_open_windows",)),
    Mutation("unsettled-final", "an attempt that does not settle ends the model-free learning (no retry on more data)",
             "controller/learning/model_free_learner.py",
             "    retry_unsettled = True",
             "    retry_unsettled = False",
             ("tests/controller/learning/test_model_free.py::"
              "test_an_attempt_that_does_not_settle_is_tried_again_on_more_data_from_the_behaviour_gain",)),
    Mutation("not-pd-final", "a critic that is not positive definite ends the model-free learning (no retry on more data)",
             "controller/learning/model_free_learner.py",
             "                v.retry = v.restart = True",
             "                pass",
             ("tests/controller/learning/test_model_free.py::"
              "test_a_critic_that_is_not_positive_definite_is_tried_again_on_more_data_from_the_behaviour_gain",)),
    Mutation("instruments-when-done", "an IV attempt starts when its instruments are done, not on its fixed tick "
             "(learning would depend on the machine's speed)",
             "controller/learning/model_free_learner.py",
             "        if self._samples < due and not self._offline:",
             "        if self._samples < due and not self._offline and not future.done():",
             ("tests/controller/learning/test_model_free.py::"
              "test_the_instruments_are_computed_off_the_control_thread_and_the_attempt_starts_on_a_fixed_tick",)),
    Mutation("clock-by-interval", "samples are judged by the interval from the previous stamp, not by the sampling clock",
             "controller/learning/sample_clock.py",
             "        if k is not None and last[1] is not None:\n            return k - last[1]",
             "        if False:\n            return k - last[1]",
             ("tests/controller/learning/test_model_free.py::test_jittered_stamps_are_judged_against_the_sampling_clock",)),
    Mutation("campaign-draws-by-order", "a campaign's drawn factors come from one generator in plan order (adding a "
             "seed changes the other flights)", "tools/campaign_spec.py",
             'rng = np.random.default_rng(int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little"))',
             "rng = np.random.default_rng(len(out))",
             ("tests/tools/test_campaign.py::test_the_plan_is_a_function_of_the_file_and_flight_ids_are_stable",)),
    Mutation("campaign-no-dedupe", "reading a campaign's results keeps a flight found in two part files twice",
             "tools/campaign_store.py",
             "    keep = sorted(first.values(), key=lambda i: ids[i])",
             "    keep = sorted(range(len(ids)), key=lambda i: ids[i])",
             ("tests/tools/test_campaign.py::test_a_flight_found_twice_counts_once_and_a_disagreeing_twin_is_refused",)),
    Mutation("campaign-refly-done", "a resumed campaign flies again the flights already done", "tools/campaign_run.py",
             "    todo = [f for f in flights if f.id not in done]",
             "    todo = list(flights)",
             ("tests/tools/test_campaign.py::test_an_interrupted_campaign_resumes_to_the_uninterrupted_results",)),
)


def by_name(names: list[str] | None) -> list[Mutation]:
    """The mutations named (all if None); an unknown name is an error that lists the known ones."""
    if not names:
        return list(MUTATIONS)
    known = {m.name: m for m in MUTATIONS}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise MutationError(f"unknown mutation(s) {', '.join(unknown)}; known: {', '.join(known)}")
    return [known[n] for n in names]


def source_files(root: Path = ROOT) -> list[str]:
    """The repository's tracked files, as they are in the working tree (uncommitted changes included)."""
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
    return [p for p in out.decode().split("\0") if p and (root / p).is_file()]


def copy_source(dest: Path, root: Path = ROOT) -> None:
    """Copy the tracked files of ``root`` into ``dest``."""
    for rel in source_files(root):
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)


_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+)", re.M)


def run_one(m: Mutation | None, tests: tuple[str, ...], timeout: float = 900.0, root: Path = ROOT,
            workdir: Path | None = None) -> Result:
    """Copy the source, apply ``m`` (None: nothing, the baseline), run ``tests`` (stop at the first failure)."""
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="uav-mutate-", dir=workdir) as tmp:
        src = Path(tmp) / "src"
        copy_source(src, root)
        if m is not None:
            m.apply(src)
        env = dict(os.environ, PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1")
        cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-o", "addopts=-rfE", *tests]
        name = m.name if m else "(none)"
        breaks = m.breaks if m else "nothing: the tests as they are"
        path = m.path if m else ""
        try:
            proc = subprocess.run(cmd, cwd=src, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return Result(name, breaks, path, tests, "timeout", wall_s=time.monotonic() - t0)
        out = proc.stdout + proc.stderr
        failed = sorted(set(_FAILED.findall(out)))
        verdict = {0: "survived", 1: "caught"}.get(proc.returncode, "error")
        tail = "" if verdict == "caught" else "\n".join(out.strip().splitlines()[-15:])
        return Result(name, breaks, path, tests, verdict, failed, time.monotonic() - t0, tail)


def table(results: list[Result]) -> str:
    """The pass as a Markdown table: mutation, what it breaks, where, the tests that caught it."""
    rows = ["| mutation | breaks | in | caught by | verdict | s |", "|---|---|---|---|---|---|"]
    for r in results:
        caught = ", ".join(f"`{f}`" for f in r.failed) or "-"
        rows.append(f"| {r.name} | {r.breaks} | `{r.path}` | {caught} | {r.verdict} | {r.wall_s:.0f} |")
    return "\n".join(rows)
