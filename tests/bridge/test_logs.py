"""Flight logs: every frame, readable by other MCAP code, validated by an independent
implementation (pymcap-cli doctor), recoverable after SIGKILL."""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as m2

from sitl_sim.link import free_udp_port
from sitl_sim.vehicle import load_vehicle
from tests.oracles import (
    gare,
    logged_iterations,
    matrices,
    relative_error,
    same_iterations,
)
from tests.waiting import wait_until

BIN = Path(sys.executable).parent



@pytest.fixture(scope="module")
def logged_flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("log")
    log, summary = tmp / "flight.mcap", tmp / "s.json"
    res = subprocess.run([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--duration", "6", "--log", str(log), "--json", str(summary)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return log, json.loads(summary.read_text())


def test_the_log_has_every_frame_and_is_written_in_log_time_order(logged_flight):
    log, summary = logged_flight
    raw = {"in": 0, "out": 0}
    decoded = {"in": 0, "out": 0}
    ticks, last_t, v_est = 0, 0, 0
    parser = m2.MAVLink(None)
    parser.robust_parsing = True
    with open(log, "rb") as fh:
        # the file's own order (chunk by chunk, record by record; not sorted by the reader)
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            assert message.log_time >= last_t
            last_t = message.log_time
            parts = channel.topic.split("/")
            if channel.topic.startswith("/mavlink/raw/"):
                assert channel.message_encoding == "mavlink" and channel.schema_id == 0
                msgs = parser.parse_buffer(message.data)  # each record is one whole frame
                assert len(msgs) == 1 and not isinstance(msgs[0], m2.MAVLink_bad_data)
                raw[parts[3]] += 1
            elif channel.topic.startswith("/mavlink/"):
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                json.loads(message.data)
                decoded[parts[2]] += 1
            elif channel.topic == "/controller/tick":
                ticks += 1
            elif channel.topic == "/controller/v_estimate":
                v_est += 1
                assert len(json.loads(message.data)["v2"]) == 3
            elif channel.topic == "/tf":
                assert schema.name == "foxglove.FrameTransform"
                tf = json.loads(message.data)
                assert tf["parent_frame_id"] == "world" and set(tf["rotation"]) == set("xyzw")
    link = summary["link"]  # the companion's own counters: every frame it sent, every vehicle frame it took
    assert raw["out"] == decoded["out"] == link["frames_sent"]
    assert raw["in"] == decoded["in"] == link["accepted"] > 0
    assert ticks == summary["ticks"] and v_est == ticks - 1


def test_the_log_passes_an_independent_validator(logged_flight):
    log, _ = logged_flight
    res = subprocess.run([str(BIN / "pymcap-cli"), "doctor", str(log)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "passed" in (res.stdout + res.stderr)


def test_uav_replay_info_and_a_foreign_file(logged_flight, tmp_path):
    log, summary = logged_flight
    res = subprocess.run([str(BIN / "uav-replay"), "info", str(log), "--json"], capture_output=True, text=True, timeout=60)
    d = json.loads(res.stdout)
    assert d["channels"]["/controller/tick"] == summary["ticks"]
    assert "flight" in d["metadata"] and float(d["metadata"]["summary"]["J1"]) == pytest.approx(summary["J1"])
    # the costs over a stretch of the flight: over all of it, the summary's own figures to the bit; split in two,
    # the stretches' means weighted by their ticks are the whole flight's
    def window(*extra: str) -> dict:
        res = subprocess.run([str(BIN / "uav-replay"), "info", str(log), "--json", *extra], capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout)["window"]
    whole = window("--from", "0")
    assert (whole["J1"], whole["J2"], whole["rms_pos"], whole["ticks"]) == \
        (summary["J1"], summary["J2"], summary["rms_pos"], summary["ticks"])
    a, b = window("--to", "2.995"), window("--from", "3")
    assert a["ticks"] + b["ticks"] == summary["ticks"] and a["ticks"] > 100 and b["ticks"] > 100
    assert (a["J1"] * a["ticks"] + b["J1"] * b["ticks"]) / summary["ticks"] == pytest.approx(summary["J1"], rel=1e-12)
    assert b["J1"] < 0.5 * a["J1"]  # the opening transient is the first seconds' cost
    res = subprocess.run([str(BIN / "uav-replay"), "info", str(log), "--from", "99"], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and "no controller ticks in [99" in res.stderr and "choose --from/--to" in res.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    res = subprocess.run([str(BIN / "uav-replay"), "info", str(junk)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and "junk.mcap" in res.stderr


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc/*/stat: field 4 is the parent)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_a_sigkilled_flight_is_recovered(tmp_path):
    vport, cport = free_udp_port(), free_udp_port()
    log = tmp_path / "killed.mcap"
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             "--speed", "4", "--quiet"])
    ctl = subprocess.Popen([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "60",
                            "--log", str(log), "--quiet", "--no-zenoh"])
    writers: list[int] = []
    try:
        # connect, stream, arm, then fly a while (at 4x real time): until the log's flushed chunks hold
        # 300 control ticks
        wait_until(lambda: _ticks_written(log) >= 300, "300 ticks in the log's flushed chunks", procs=(sitl, ctl),
                   every=0.2)
        writers = _children(ctl.pid)
        assert writers  # the log's writer process
        os.kill(ctl.pid, signal.SIGKILL)
        ctl.wait(timeout=10)
        # the orphaned writer notices, finishes the file with what it has and exits (no process left over)
        end = time.monotonic() + 10
        while time.monotonic() < end and any(Path(f"/proc/{w}").exists() for w in writers):
            time.sleep(0.1)
        assert not any(Path(f"/proc/{w}").exists() for w in writers)
    finally:
        for p in (ctl, sitl):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
        for w in writers:
            try:
                os.kill(w, signal.SIGKILL)
            except ProcessLookupError:
                pass
    size = log.stat().st_size
    assert size > 10_000
    summary, chunks = _chunks(log)
    assert summary is not None  # finished by the writer: a complete MCAP file
    everything = [m for c in chunks for m in c]
    assert len(everything) > 1000 and sum(m[0] == "/controller/tick" for m in everything) > 100
    # --recover on the complete file: every message, and it says the file was complete
    out = tmp_path / "recovered.mcap"
    meta = _recover(log, out, len(everything))
    assert meta["end"] == "complete" and _messages(out) == everything
    # cut the file in the middle of a chunk: recovered are exactly the messages of the chunks wholly
    # before the cut (a compressed chunk cut short is lost whole), and it says it stopped early
    index = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(index) == len(chunks) >= 3
    k = len(index) // 2
    cut = index[k].chunk_start_offset + index[k].chunk_length // 2
    cut_log = tmp_path / "cut.mcap"
    cut_log.write_bytes(log.read_bytes()[:cut])
    kept = [m for c in chunks[:k] for m in c]
    assert 0 < len(kept) < len(everything)
    out = tmp_path / "recovered_cut.mcap"
    meta = _recover(cut_log, out, len(kept))
    assert meta["end"] != "complete" and "stopped at the first damaged or missing record" in meta["end"]
    assert _messages(out) == kept


def _ticks_written(path: Path) -> int:
    """How many /controller/tick messages the complete chunks of a log being written hold (read by the mcap
    library's stream reader, up to where the file ends inside a record)."""
    from mcap.reader import breakup_chunk
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader

    if not path.exists():
        return 0
    topics, n = {}, 0
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, emit_chunks=True, validate_crcs=True).records:
                for r in breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else [rec]:
                    if isinstance(r, Channel):
                        topics[r.id] = r.topic
                    elif isinstance(r, Message) and topics.get(r.channel_id) == "/controller/tick":
                        n += 1
        except Exception:  # noqa: BLE001 - the file ends inside a record (being written): what came before counts
            pass
    return n


def _chunks(path: Path) -> tuple:
    """(summary, per chunk in file order its messages (topic, log_time, sequence, data)), read by the
    mcap library itself (its stream reader, chunk by chunk), not by uav-replay."""
    from mcap.reader import breakup_chunk
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
        fh.seek(0)
        topics = {c.id: c.topic for c in summary.channels.values()}
        chunks = [[(topics[m.channel_id], m.log_time, m.sequence, m.data)
                   for m in breakup_chunk(rec, validate_crc=True) if isinstance(m, Message)]
                  for rec in StreamReader(fh, emit_chunks=True, validate_crcs=True).records if isinstance(rec, Chunk)]
    return summary, chunks


def _messages(path: Path) -> list[tuple]:
    """Every message of a (well-formed) file in its own order: (topic, log_time, sequence, data)."""
    with open(path, "rb") as fh:
        return [(ch.topic, m.log_time, m.sequence, m.data)
                for _, ch, m in make_reader(fh).iter_messages(log_time_order=False)]


def _recover(src: Path, dst: Path, n: int) -> dict:
    """uav-replay --recover SRC DST: it must say it recovered n messages, in its output and in DST's
    metadata; returns that metadata."""
    res = subprocess.run([str(BIN / "uav-replay"), "--recover", str(src), str(dst)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert f"recovered {n} messages into {dst}" in res.stdout, res.stdout
    with open(dst, "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}["recovered"]
        assert reader.get_summary().statistics.message_count == n
    assert meta["messages"] == str(n) and meta["from"] == str(src) and f"({meta['end']})" in res.stdout
    return meta


GUIDE = Path(__file__).resolve().parents[2] / "docs" / "logs.md"


def guide_commands(page: Path = GUIDE) -> list[list[str]]:
    """The quick start of docs/logs.md: the lines of the code block after its marker, comments cut."""
    text = page.read_text()
    block = text[text.index("<!-- quick start:"):].split("```", 2)[1]
    return [shlex.split(line.split("#", 1)[0]) for line in block.splitlines()[1:] if line.split("#", 1)[0].strip()]


@pytest.fixture(scope="module")
def learned_log(tmp_path_factory) -> tuple[Path, Path]:
    """docs/logs.md's quick start, run as written in an empty directory: a 30-s paper flight's log (both
    games learned, at 26.5 s) and its relearn JSON."""
    cwd = tmp_path_factory.mktemp("guide")
    commands = guide_commands()
    assert [c[:2] for c in commands] == [["uav-fly", "--duration"], ["uav-replay", "info"], ["uav-replay", "relearn"]]
    for cmd in commands:
        res = subprocess.run([str(BIN / cmd[0]), *cmd[1:]], cwd=cwd, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, (cmd, res.stderr[-2000:])
    return cwd / "out" / "logs" / "first.mcap", cwd / "out" / "logs" / "relearn.json"


def test_relearning_from_the_log_gives_the_flights_weights_bit_for_bit(learned_log, tmp_path):
    log, relearned = learned_log
    out = tmp_path / "relearn.json"
    d = json.loads(relearned.read_text())
    flown = logged_iterations(log)
    v = load_vehicle()  # the vehicle file flown (the default), the plant and the companion's belief alike
    for game in ("position", "attitude"):
        hist = d[game]["history"]
        assert d[game]["iterations"] == len(hist) >= 2 and d[game]["P"] == hist[-1]["P"]
        # relearned = flown: every quantity of every iteration the flight logged (P, K, L, W_c, step,
        # residual, windows), bit for bit, read from the log here; and the tool says so
        assert same_iterations(hist, flown[game])
        assert d[game]["identical_to_flight"] is True
        # the nominal plant: nominal = flown; its GARE solved here, and the tool reports that error
        P, _, _ = gare(*matrices(v.body, game))
        err = relative_error(d[game]["P"], P)
        assert err < 0.02 and d[game]["error_vs_nominal"]["P"] == pytest.approx(err, abs=1e-9)
    # a log whose last attitude iteration differs from what the data give in one bit of L = W_dᵀ alone:
    # the tool must not call that identical
    tampered = tmp_path / "tampered.mcap"
    copy_learner_log(log, tampered, tamper=("attitude", "L"))
    res = subprocess.run([str(BIN / "uav-replay"), "relearn", str(tampered), "--json", str(out)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    t = json.loads(out.read_text())
    assert t["attitude"]["identical_to_flight"] is False and t["position"]["identical_to_flight"] is True
    assert not same_iterations(t["attitude"]["history"], logged_iterations(tampered)["attitude"])
    res = subprocess.run([str(BIN / "uav-replay"), "relearn", str(log), "--solver", "ls", "--json", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and json.loads(out.read_text())["solver"] == "ls"
    # the paper's figures straight from the log
    res = subprocess.run([str(BIN / "uav-plot"), str(log), "--out", str(tmp_path / "plots")], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    for name in ("xy.png", "path3d.png", "errors.png", f"states_{log.stem}.png", f"convergence_{log.stem}.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:4] == b"\x89PNG"


def copy_learner_log(src: Path, dst: Path, tamper: tuple[str, str] | None = None) -> None:
    """What uav-replay relearn reads of a log (metadata, attachments, /learner/ records), copied; with
    ``tamper`` = (game, key), the first number of that key of the game's last iteration moved by one ulp."""
    from mcap.writer import Writer

    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        records = [r for r in reader.iter_messages(log_time_order=False) if r[1].topic.startswith("/learner/")]
        last = max(i for i, r in enumerate(records) if tamper and r[1].topic == f"/learner/{tamper[0]}/iteration") \
            if tamper else -1
        w = Writer(fout)
        w.start(profile="", library=reader.get_header().library + " (copied by test_logs)")
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for i, (schema, ch, msg) in enumerate(records):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if ch.id not in channels:
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, schemas.get(ch.schema_id, 0),
                                                     dict(ch.metadata))
            data = msg.data
            if i == last:
                rec = json.loads(data)
                row = rec[tamper[1]][0]
                row[0] = math.nextafter(row[0], math.inf)
                data = json.dumps(rec).encode()
            w.add_message(channels[ch.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()


def test_tlog_round_trip_and_pymavlinks_own_tlog_reader(logged_flight, tmp_path):
    log, _ = logged_flight
    tlog, back = tmp_path / "f.tlog", tmp_path / "back.mcap"
    for cmd in (["to-tlog", str(log), str(tlog)], ["from-tlog", str(tlog), str(back)]):
        res = subprocess.run([str(BIN / "uav-replay"), *cmd], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr

    def frames(path, topics):
        with open(path, "rb") as fh:
            return [m.data for _, _, m in make_reader(fh).iter_messages(topics=topics)]

    original = frames(log, ["/mavlink/raw/in", "/mavlink/raw/out"])
    assert frames(back, ["/mavlink/raw/in"]) == original  # every frame, byte for byte, in log-time order
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    reader = mavutil.mavlink_connection(str(tlog))  # what MAVProxy uses to read a .tlog
    n = 0
    while reader.recv_match() is not None:
        n += 1
    assert n == len(original)


def test_send_replays_the_vehicle_stream(logged_flight):
    log, _ = logged_flight
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)  # keep up even on a loaded machine
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        port = rx.getsockname()[1]
        proc = subprocess.Popen([str(BIN / "uav-replay"), "send", str(log), "--to", f"127.0.0.1:{port}", "--speed", "5"],
                                stdout=subprocess.PIPE, text=True)
        got = 0
        try:
            while True:
                rx.recvfrom(65535)
                got += 1
                rx.settimeout(1.0)
        except socket.timeout:
            pass
        out, _ = proc.communicate(timeout=60)
    sent = int(out.split()[2])
    with open(log, "rb") as fh:
        expected = sum(1 for _ in make_reader(fh).iter_messages(topics=["/mavlink/raw/in"]))
    assert sent == expected and got >= 0.9 * expected  # UDP: a loaded machine may drop a few


def _paper_disturbance(t: float) -> list[float]:
    """SPEC §3's d_ζ: a(t) = [0.2 sin(0.1 t), 0.2 cos(0.1 t), 0.1] in its first window, 18.75..25 s (T = 150 s)."""
    return [0.2 * math.sin(0.1 * t), 0.2 * math.cos(0.1 * t), 0.1] if 18.75 <= t <= 25.0 else [0.0, 0.0, 0.0]


def test_the_sitl_logs_its_ground_truth_and_the_companion_sees_the_same_vehicle(tmp_path):
    """22 s of the paper scenario: into its first disturbance window (18.75..25 s). Every controller
    tick's measurement is the truth of that step, before and while the disturbance acts."""
    vport, cport = free_udp_port(), free_udp_port()
    truth, flight = tmp_path / "truth.mcap", tmp_path / "flight.mcap"
    sitl = subprocess.Popen([str(BIN / "uav-sitl"), "--local", f"127.0.0.1:{vport}", "--remote", f"127.0.0.1:{cport}",
                             "--lockstep", "--duration", "30", "--log", str(truth), "--quiet"])
    try:
        res = subprocess.run([str(BIN / "uav-ctl"), "--connect", f"udpin:127.0.0.1:{cport}", "--duration", "22",
                              "--log", str(flight), "--quiet", "--no-zenoh"], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
    finally:
        sitl.send_signal(signal.SIGTERM)
        sitl.wait(timeout=20)
    with open(truth, "rb") as fh:
        states = {json.loads(m.data)["time_boot_ms"]: json.loads(m.data)
                  for _, _, m in make_reader(fh).iter_messages(topics=["/truth/state"])}
    with open(flight, "rb") as fh:
        ticks = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/controller/tick"])]
    # the disturbance the SITL logged is SPEC §3's, at every step: none before 18.75 s, a(t) after
    disturbed = 0
    for st in states.values():
        t = st["scenario_t"]
        assert st["d_force"] == pytest.approx(_paper_disturbance(t) if t is not None else [0.0] * 3, abs=1e-12), t
        disturbed += st["d_force"] != [0.0, 0.0, 0.0]
    assert disturbed >= 300  # 18.75..22 s at 100 Hz
    assert len(ticks) >= 2200
    in_window = 0
    for tk in ticks:  # every tick
        st = states[tk["time_boot_ms"]]  # (each tick's sample is a step the SITL logged)
        # what the controller measured (float32 over MAVLink, NED -> ENU) is the truth of that step
        assert tk["position"] == pytest.approx(st["position"], abs=1e-5), tk["time_boot_ms"]
        assert tk["euler"] == pytest.approx(st["euler"], abs=1e-5), tk["time_boot_ms"]
        in_window += st["d_force"] != [0.0, 0.0, 0.0]
    assert in_window >= 300  # ... and the comparison covers the disturbed steps


LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "flight-layout.json"
SCHEMAS_3D = {"foxglove.FrameTransform", "foxglove.PoseInFrame"}


def _field(message: dict, path: str):  # noqa: ANN202 - what a Foxglove message path's field part names
    """``a.b[0][1]`` in a decoded JSON message; KeyError/IndexError/TypeError if it names nothing."""
    value = message
    for name, index in re.findall(r"\.?([A-Za-z_]\w*)|\[(\d+)\]", path):
        value = value[name] if name else value[int(index)]
    return value


def test_the_foxglove_layout_names_only_what_a_fresh_flight_log_has(learned_log):
    learned_log = learned_log[0]
    """docs/foxglove/flight-layout.json: every panel of the mosaic is configured (and once); every topic it
    shows is a channel of a fresh flight's log, the 3-D panel's with a Foxglove schema; every plotted path
    is a number in that channel's messages."""
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]

    def leaves(node):  # noqa: ANN001, ANN202
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    paths = [p["value"] for cfg in panels.values() for p in cfg.get("paths", [])]
    topics_3d = [t for pid, cfg in panels.items() if pid.startswith("3D!") for t in cfg["topics"]]
    raw = [cfg["topicPath"] for pid, cfg in panels.items() if pid.startswith("RawMessages!")]
    assert paths and topics_3d and raw
    first: dict[str, tuple[str, dict]] = {}
    with open(learned_log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in first and channel.message_encoding == "json":
                first[channel.topic] = (schema.name if schema else "", json.loads(message.data))
    for topic in topics_3d:
        assert topic in first and first[topic][0] in SCHEMAS_3D, (topic, first.get(topic, ("absent",))[0])
    for topic in raw:
        assert topic in first, topic
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic in first, f"{path}: no channel {topic} in a fresh flight's log"
        value = _field(first[topic][1], fields)
        assert isinstance(value, (int, float)) and math.isfinite(value), (path, value)
    with pytest.raises((KeyError, IndexError, TypeError)):  # the check can fail: a field the log does not have
        _field(first["/controller/tick"][1], "xi3[0]")


def test_a_stalled_writer_never_holds_the_tick_and_loses_nothing(tmp_path):
    """The companion hands the writer process its records through a pipe it never waits on: with the
    writer stopped (SIGSTOP) the pipe fills, the records wait in the companion, every call returns;
    once the writer runs again the file holds every frame, in order."""
    from bridge.framing import make_mav, pack_frames
    from bridge.mcap_log import ProcessFlightLog, read_log

    log = ProcessFlightLog(tmp_path / "stalled.mcap", {"test": "stall"})
    os.kill(log._proc.pid, signal.SIGSTOP)
    try:
        mav = make_mav(1, 1)
        n = 60_000  # more than the pipe holds (1 MB asked for)
        for k in range(n):
            att = m2.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
            log.frame("in", att, pack_frames(mav, att)[0], t_ns=1_000_000 + k)
            if k % 10 == 9:
                log._flush()  # a tick's end
        assert len(log._backlog) > 0 and log.dropped == 0  # the pipe is full; the rest waits, nothing dropped
    finally:
        os.kill(log._proc.pid, signal.SIGCONT)
    log.close()
    with read_log(tmp_path / "stalled.mcap") as reader:
        stamps = [m2.MAVLink(None).decode(bytearray(msg.data)).time_boot_ms
                  for _, ch, msg in reader.iter_messages(log_time_order=False) if ch.topic == "/mavlink/raw/in"]
    assert stamps == list(range(n))
