"""Bad files and options: every console script says what is wrong in one line and exits non-zero.

Each case runs a console script as its own process on a broken input (a corrupt vehicle file, a
malformed trajectory or disturbance CSV, a truncated, foreign or non-MCAP log, a garbage tlog, a bad
signing key, a UDP port in use, an impossible number) and checks: a non-zero exit status, no Python
traceback, and a last stderr line ``PROG: error: ...`` that names the file and what is wrong. The
cases run a few at a time (most fail within a second, before any numba kernel is compiled); the
truncated log is cut from a real two-second flight.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
TIMEOUT = 60.0  # [s] per process; none of them should get near it


@dataclass(frozen=True)
class Case:
    """``prog args...`` (``{name}`` in an argument: a file or port of the fixture) and the words its
    last stderr line must hold (``{name}`` also allowed)."""

    id: str
    prog: str
    args: tuple[str, ...]
    needles: tuple[str, ...]
    one_line: bool = True  # the error is all of stderr (argparse errors have a usage line before)


def _c(id_: str, prog: str, args: str, *needles: str, one_line: bool = True) -> Case:
    return Case(id_, prog, tuple(args.split()), needles, one_line)


SITL = "--local 127.0.0.1:0 --remote 127.0.0.1:9 --quiet"
CTL = "--no-zenoh --connect udpin:127.0.0.1:0 --heartbeat-timeout 1 --quiet"

CASES = [
    # ------------------------------------------------------------------ vehicle files
    _c("sitl-vehicle-missing", "uav-sitl", f"{SITL} --vehicle {{dir}}/nope.toml", "nope.toml", "cannot read"),
    _c("sitl-vehicle-random-bytes", "uav-sitl", f"{SITL} --vehicle {{v_random}}", "{v_random}", "not a text file"),
    _c("sitl-vehicle-misspelt-key", "uav-sitl", f"{SITL} --vehicle {{v_typo}}", "{v_typo}", "[body]", "mas"),
    _c("sitl-vehicle-wrong-type", "uav-sitl", f"{SITL} --vehicle {{v_type}}", "{v_type}", "mass", "number", "heavy"),
    _c("sitl-vehicle-negative-mass", "uav-sitl", f"{SITL} --vehicle {{v_negative}}", "{v_negative}", "mass", "> 0",
       "-1.0"),
    _c("sitl-vehicle-nan", "uav-sitl", f"{SITL} --vehicle {{v_nan}}", "{v_nan}", "inertia", "finite"),
    _c("sitl-vehicle-bad-json", "uav-sitl", f"{SITL} --vehicle {{v_json}}", "{v_json}", "not valid JSON"),
    _c("ctl-vehicle-random-bytes", "uav-ctl", f"{CTL} --vehicle {{v_random}}", "{v_random}", "not a text file"),
    _c("learn-vehicle-negative-mass", "uav-learn", "--vehicle {v_negative}", "{v_negative}", "mass"),
    _c("compare-vehicle-wrong-type", "uav-compare", "--vehicle {v_type} --jobs 1", "{v_type}", "mass"),
    # ------------------------------------------------------------------ trajectory CSV
    _c("ctl-reference-missing", "uav-ctl", f"{CTL} --reference {{dir}}/nope.csv", "nope.csv", "cannot read"),
    _c("ctl-reference-non-numeric", "uav-ctl", f"{CTL} --reference {{r_text}}", "{r_text}", "line 4", "column y",
       "'north'", "not a number"),
    _c("ctl-reference-columns", "uav-ctl", f"{CTL} --reference {{r_columns}}", "{r_columns}", "line 3", "3 values",
       "expected 4"),
    _c("ctl-reference-nan", "uav-ctl", f"{CTL} --reference {{r_nan}}", "{r_nan}", "line 3", "column z", "finite"),
    _c("fly-reference-non-numeric", "uav-fly", "--no-zenoh --no-log --duration 5 --reference {r_text}", "{r_text}",
       "column y"),
    # ------------------------------------------------------------------ disturbance CSV
    _c("sitl-disturbance-missing", "uav-sitl", f"{SITL} --disturbance {{dir}}/nope.csv", "nope.csv", "cannot read"),
    _c("sitl-disturbance-empty", "uav-sitl", f"{SITL} --disturbance {{r_empty}}", "{r_empty}", "empty"),
    _c("sitl-disturbance-non-numeric", "uav-sitl", f"{SITL} --disturbance {{d_text}}", "{d_text}", "line 3",
       "column fx", "'strong'"),
    _c("sitl-disturbance-columns", "uav-sitl", f"{SITL} --disturbance {{d_columns}}", "{d_columns}", "line 3",
       "1 values", "expected 2"),
    _c("sitl-param-unknown", "uav-sitl", f"{SITL} --param COM_OBL_RC_AKT=4", "COM_OBL_RC_AKT", "no such parameter",
       "COM_OBL_RC_ACT"),
    _c("sitl-param-unmodelled", "uav-sitl", f"{SITL} --param COM_OBL_RC_ACT=3", "COM_OBL_RC_ACT=3", "only 0,1,4,5,7"),
    _c("sitl-param-not-a-number", "uav-sitl", f"{SITL} --param COM_OBL_RC_ACT", "NAME=VALUE", "COM_OBL_RC_ACT",
       one_line=False),
    _c("sitl-disturbance-time", "uav-sitl", f"{SITL} --disturbance {{d_time}}", "{d_time}", "line 4", "increase"),
    _c("sitl-disturbance-nan", "uav-sitl", f"{SITL} --disturbance {{d_nan}}", "{d_nan}", "line 2", "column fx",
       "finite"),
    # ------------------------------------------------------------------ MCAP logs and tlogs
    _c("replay-info-missing", "uav-replay", "info {dir}/nope.mcap", "nope.mcap", "cannot read"),
    _c("replay-info-truncated", "uav-replay", "info {truncated}", "{truncated}", "cut short", "--recover"),
    _c("replay-info-damaged", "uav-replay", "info {damaged}", "{damaged}", "damaged", "--recover"),
    _c("replay-info-foreign", "uav-replay", "info {foreign}", "{foreign}", "/chatter", "not a log of uav-ctl"),
    _c("replay-info-png", "uav-replay", "info {png}", "{png}", "not an MCAP file", "PNG"),
    _c("replay-info-random-bytes", "uav-replay", "info {m_random}", "{m_random}", "not an MCAP file"),
    _c("replay-info-empty", "uav-replay", "info {m_empty}", "{m_empty}", "empty"),
    _c("replay-relearn-truncated", "uav-replay", "relearn {truncated}", "{truncated}", "cut short", "--recover"),
    _c("replay-relearn-foreign", "uav-replay", "relearn {foreign}", "{foreign}", "not a log of uav-ctl"),
    _c("replay-to-tlog-truncated", "uav-replay", "to-tlog {truncated} {dir}/out.tlog", "{truncated}", "--recover"),
    _c("replay-to-tlog-foreign", "uav-replay", "to-tlog {foreign} {dir}/out2.tlog", "{foreign}", "/chatter"),
    _c("replay-send-foreign", "uav-replay", "send {foreign} --to 127.0.0.1:9", "{foreign}", "not a log of uav-ctl"),
    _c("replay-send-png", "uav-replay", "send {png} --to 127.0.0.1:9", "{png}", "not an MCAP file"),
    _c("replay-send-bad-address", "uav-replay", "send {foreign} --to nowhere", "--to", "HOST:PORT"),
    _c("replay-recover-png", "uav-replay", "--recover {png} {dir}/rec.mcap", "{png}", "not an MCAP file"),
    _c("replay-from-tlog-garbage", "uav-replay", "from-tlog {tlog_garbage} {dir}/from.mcap", "{tlog_garbage}",
       "not a .tlog"),
    _c("replay-from-tlog-empty", "uav-replay", "from-tlog {m_empty} {dir}/from2.mcap", "{m_empty}", "empty"),
    _c("plot-truncated", "uav-plot", "{truncated} --out {dir}/plots", "{truncated}", "cut short", "--recover"),
    _c("plot-foreign", "uav-plot", "{foreign} --out {dir}/plots", "{foreign}", "not a log of uav-ctl"),
    _c("plot-random-bytes", "uav-plot", "{m_random} --out {dir}/plots", "{m_random}", "not an MCAP file"),
    # ------------------------------------------------------------------ learner settings (--learner PRESET|FILE)
    _c("learn-learner-unknown-preset", "uav-learn", "--learner model-free-ekff", "model-free-ekff", "preset",
       "model-free-ekf"),
    _c("ctl-learner-misspelt-key", "uav-ctl", f"{CTL} --learner {{l_typo}}", "{l_typo}", "model_free.max_retry",
       "model_free.max_retries"),
    _c("fly-learner-bad-estimator", "uav-fly", "--learner {l_estimator} --no-log", "{l_estimator}", "estimator",
       "iv-position"),
    _c("learn-learner-wrong-type", "uav-learn", "--learner {l_type}", "{l_type}", "bridge_lost", "bool"),
    # ------------------------------------------------------------------ signing keys
    _c("sitl-key-missing", "uav-sitl", f"{SITL} --signing-key {{dir}}/nope.key", "nope.key", "cannot read"),
    _c("sitl-key-wrong-length", "uav-sitl", f"{SITL} --signing-key {{key_short}}", "{key_short}", "32 raw bytes",
       "5 bytes"),
    _c("ctl-key-wrong-length", "uav-ctl", f"{CTL} --signing-key {{key_short}}", "{key_short}", "64 hex digits"),
    # ------------------------------------------------------------------ ports in use (bound by the fixture)
    _c("sitl-port-in-use", "uav-sitl", "--local 127.0.0.1:{busy_a} --remote 127.0.0.1:9 --quiet", "{busy_a}",
       "cannot bind", "Address already in use", "--local"),
    _c("ctl-port-in-use", "uav-ctl", "--no-zenoh --quiet --connect udpin:127.0.0.1:{busy_a}", "{busy_a}",
       "cannot bind", "--connect"),
    _c("faultproxy-up-in-use", "uav-faultproxy", "--up {busy_a} --vehicle 9 --companion 9", "{busy_a}",
       "cannot bind", "--up/--down"),
    _c("faultproxy-down-in-use", "uav-faultproxy", "--down {busy_b} --vehicle 9 --companion 9", "{busy_b}",
       "cannot bind"),
    # ------------------------------------------------------------------ impossible numbers and outputs
    _c("sitl-negative-duration", "uav-sitl", f"{SITL} --duration -1", "--duration", "> 0", one_line=False),
    _c("sitl-nan-speed", "uav-sitl", f"{SITL} --speed nan", "--speed", "finite", one_line=False),
    _c("ctl-nan-duration", "uav-ctl", f"{CTL} --duration nan", "--duration", "finite", one_line=False),
    _c("replay-send-zero-speed", "uav-replay", "send {foreign} --to 127.0.0.1:9 --speed 0", "--speed", one_line=False),
    _c("faultproxy-port-range", "uav-faultproxy", "--vehicle 70000 --companion 9", "--vehicle", "65535",
       one_line=False),
    _c("faultproxy-bad-blackout", "uav-faultproxy", "--vehicle 9 --companion 9 --up-blackout soon", "'soon'",
       "START+DURATION"),
    _c("faultproxy-nan-delay", "uav-faultproxy", "--vehicle 9 --companion 9 --both-delay nan", "--both-delay",
       one_line=False),
    _c("watch-nan-duration", "uav-watch", "--duration nan", "--duration", one_line=False),
    _c("watch-zenoh-config-missing", "uav-watch", "--zenoh-config {dir}/nope.json5", "nope.json5", "cannot read"),
    _c("bench-json-nowhere", "uav-bench", "sitl --json {dir}/no/such/dir/b.json", "--json", "does not exist"),
    _c("bench-zero-repeat", "uav-bench", "learner --repeat 0", "--repeat", one_line=False),
    _c("demo-nan-altitude", "uav-demo", "--altitude nan", "--altitude", one_line=False),
]


def _write_files(d: Path) -> dict[str, str]:
    """Every broken input file of the cases (but the logs), by name."""
    import random

    rng = random.Random(7)
    noise = bytes([0xFF, 0xFE, 0x00, 0xC3]) + bytes(rng.randrange(256) for _ in range(300))
    texts: dict[str, str | bytes] = {
        "v_random.toml": noise,
        "v_badtoml.toml": "[body]\nmass = = 2\n",
        "v_typo.toml": "[body]\nmas = 2.0\n",
        "v_type.toml": '[body]\nmass = "heavy"\n',
        "v_negative.toml": "[body]\nmass = -1.0\n",
        "v_nan.toml": "[body]\ninertia = [0.16, nan, 0.32]\n",
        "v_table.toml": "rotors = 4\n",
        "v_json.json": '{"body": {"mass": 2.0}',
        "r_empty.csv": "",
        "r_random.csv": noise,
        "r_header.csv": "time,x,y,z\n0,0,0,1\n1,1,0,1\n",
        "r_text.csv": "# climb\nt,x,y,z\n0,0,0,1\n1,1,north,1\n",
        "r_columns.csv": "t,x,y,z\n0,0,0,1\n1,1,1\n",
        "r_time.csv": "t,x,y,z\n0,0,0,1\n2,1,0,1\n1,2,0,1\n",
        "r_nan.csv": "t,x,y,z\n0,0,0,1\n1,1,0,nan\n",
        "r_one.csv": "t,x,y,z\n0,0,0,1\n",
        "d_header.csv": "t,fx,gust\n0,1,1\n1,2,2\n",
        "d_text.csv": "t,fx\n0,1\n1,strong\n",
        "d_columns.csv": "t,fx\n0,1\n1\n",
        "d_time.csv": "t,fx\n0,1\n1,1\n1,2\n",
        "d_nan.csv": "t,fx\n0,nan\n1,2\n",
        "key_short.key": b"short",
        "l_typo.toml": 'base = "model-free"\n[model_free]\nmax_retry = 8\n',
        "l_estimator.toml": '[model_free]\nestimator = "instrumental"\n',
        "l_type.toml": '[model_free]\nbridge_lost = "yes"\n',
        "tlog_garbage.tlog": noise,
        "m_random.mcap": noise,
        "m_empty.mcap": b"",
        "png.mcap": b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + noise,
    }
    out = {"dir": str(d)}
    for name, content in texts.items():
        path = d / name
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        out[name.split(".")[0]] = str(path)
    return out


def _write_logs(d: Path, flight: Path) -> dict[str, str]:
    """A truncated and a damaged copy of a real flight log, and a valid MCAP file of someone else's."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    data = flight.read_bytes()
    truncated, damaged, foreign = d / "truncated.mcap", d / "damaged.mcap", d / "foreign.mcap"
    with open(flight, "rb") as fh:
        summary = make_reader(fh).get_summary()
    # the first chunk that holds controller ticks (uav-replay info reads those; an earlier chunk, flushed
    # before the flight, may hold none and is then never read: the test passed or failed with the machine's
    # load and speed)
    tick = next(c.id for c in summary.channels.values() if c.topic == "/controller/tick")
    chunk = next(c for c in summary.chunk_indexes if tick in c.message_index_offsets)
    # what a killed writer leaves behind: cut 7 bytes into the record after that chunk and its message
    # indexes (a fixed 60 % of the file fell inside that chunk when the flight ran faster: nothing to recover)
    cut = chunk.chunk_start_offset + chunk.chunk_length + chunk.message_index_length + 7
    truncated.write_bytes(data[:cut])
    # that chunk damaged from its records' first byte (MCAP Chunk: opcode, length, start and end time,
    # uncompressed size, CRC, compression string, records length, records)
    at = chunk.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4
    at += 4 + int.from_bytes(data[at:at + 4], "little") + 8
    damaged.write_bytes(data[:at] + bytes(b ^ 0x5A for b in data[at:at + 64]) + data[at + 64:])
    with open(foreign, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1", library="someone-else 1.0")
        schema = w.register_schema("std_msgs/String", "ros1msg", b"string data")
        channel = w.register_channel("/chatter", "ros1", schema)
        for i in range(10):
            w.add_message(channel, log_time=i * 1000, data=b"\x05\x00\x00\x00hello", publish_time=i * 1000)
        w.finish()
    return {"truncated": str(truncated), "damaged": str(damaged), "foreign": str(foreign)}


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT, stdin=subprocess.DEVNULL,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _needs_logs(case: Case) -> bool:
    return any(key in arg for arg in case.args for key in ("{truncated}", "{damaged}", "{foreign}"))


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Iterator[dict[str, tuple[subprocess.CompletedProcess, Callable[[str], str]]]]:
    """Every case run, four processes at a time, with the function that fills in its names; the cases
    on logs wait for the short flight that the others run beside."""
    d = tmp_path_factory.mktemp("bad")
    names = _write_files(d)
    fill = lambda text: text.format(**names)  # noqa: E731
    flight = d / "flight.mcap"
    fly = subprocess.Popen([str(BIN / "uav-fly"), "--quiet", "--no-zenoh", "--duration", "2", "--log", str(flight)],
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    busy = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for s in busy:
            s.bind(("127.0.0.1", 0))
        names["busy_a"], names["busy_b"] = (str(s.getsockname()[1]) for s in busy)
        with ThreadPoolExecutor(max_workers=4) as pool:
            run = lambda c: pool.submit(_run, [str(BIN / c.prog), *(fill(a) for a in c.args)])  # noqa: E731
            futures = {c.id: run(c) for c in CASES if not _needs_logs(c)}
            _, err = fly.communicate(timeout=TIMEOUT)
            assert fly.returncode == 0 and flight.exists(), err
            names.update(_write_logs(d, flight))
            futures |= {c.id: run(c) for c in CASES if _needs_logs(c)}
            out = {cid: (f.result(), fill) for cid, f in futures.items()}
    finally:
        if fly.poll() is None:
            fly.kill()
            fly.wait()
        for s in busy:
            s.close()
    yield out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_one_clear_error_line(case: Case, results) -> None:
    res, fill = results[case.id]
    assert res.returncode not in (0, None), (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert lines, "nothing on stderr"
    last = lines[-1]
    assert re.match(rf"{case.prog}( [a-z-]+)?: error: ", last), res.stderr  # argparse: 'uav-replay send: error:'
    for needle in case.needles:
        assert fill(needle) in last, (needle, last)
    if case.one_line:
        assert len(lines) == 1, res.stderr


COVERED = ("uav-sitl", "uav-ctl", "uav-fly", "uav-learn", "uav-compare", "uav-plot", "uav-replay", "uav-watch",
           "uav-faultproxy", "uav-bench", "uav-demo")


def test_the_console_scripts_all_have_cases() -> None:
    import tomllib

    scripts = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(COVERED) <= set(scripts) and {c.prog for c in CASES} == set(COVERED)


def test_a_truncated_log_is_recovered_as_its_error_says(results, tmp_path) -> None:
    res, fill = results["replay-info-truncated"]
    out = tmp_path / "recovered.mcap"
    rec = _run([str(BIN / "uav-replay"), "--recover", fill("{truncated}"), str(out)])
    assert rec.returncode == 0, rec.stderr
    info = _run([str(BIN / "uav-replay"), "info", str(out)])
    assert info.returncode == 0 and "/controller/tick" in info.stdout, info.stderr


# ---------------------------------------------------------------------- the loaders' messages, in process
@pytest.mark.parametrize("text, needles", [
    ("", ["is empty"]),
    (b"\xff\xfe\x00garbage", ["not a text CSV file"]),
    ("time,x,y,z\n0,0,0,1\n1,1,0,1\n", ["line 1", "header must be t,x,y,z"]),
    ("t,x,y,z\n0,0,0,1\n2,1,0,1\n1,2,0,1\n", ["line 4", "t = 1 after 2", "increase"]),
    ("t,x,y,z\n0,0,0,1\n", ["at least two rows"]),
    ("t,x,y,z,yaw\n0,0,0,1,0\n1,1,0,1\n", ["line 3", "4 values, expected 5"]),
    ("# comment\n\nt,x,y,z\n0,0,0,1\n1,1,0,inf\n", ["line 5", "column z", "finite"]),
])
def test_trajectory_file_errors_name_the_file_line_and_column(tmp_path, text, needles) -> None:
    from controller.reference import ReferenceFileError, make_trajectory

    f = tmp_path / "traj.csv"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ReferenceFileError) as exc:
        make_trajectory(str(f))
    assert f"trajectory file {f}" in str(exc.value)
    for needle in needles:
        assert needle in str(exc.value)


@pytest.mark.parametrize("text, needles", [
    (b"\xff\xfe\x00garbage", ["not a text CSV file"]),
    ("t,fx,gust\n0,1,1\n1,2,2\n", ["line 1", "gust"]),
    ("t,fx,fx\n0,1,1\n1,2,2\n", ["each once"]),
    ("# gust\nt,fx\n0,1\n", ["at least two rows"]),
    ("t,fx\n0,1\n1,2,3\n", ["line 3", "3 values, expected 2"]),
])
def test_disturbance_file_errors_name_the_file_line_and_column(tmp_path, text, needles) -> None:
    from sitl_sim.disturbance import DisturbanceFileError, ProfileDisturbance

    f = tmp_path / "wind.csv"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(DisturbanceFileError) as exc:
        ProfileDisturbance.from_csv(f)
    assert f"disturbance file {f}" in str(exc.value)
    for needle in needles:
        assert needle in str(exc.value)


def test_a_vehicle_file_of_random_bytes_is_not_a_unicode_error(tmp_path) -> None:
    from sitl_sim.vehicle import VehicleFileError, load_vehicle

    f = tmp_path / "v.toml"
    f.write_bytes(b"\xff\xfe\x00\xc3garbage")
    with pytest.raises(VehicleFileError, match="not a text file"):
        load_vehicle(f)


def test_describe_drops_the_errno_prefix() -> None:
    from tools.cli_errors import describe

    assert describe(FileNotFoundError(2, "No such file or directory", "x.mcap")) == \
        "cannot open x.mcap: No such file or directory"
    assert describe(OSError(98, "cannot bind UDP 127.0.0.1:1 (Address already in use)")).startswith("cannot bind")
    assert describe(ValueError("two\nlines")) == "two lines"
