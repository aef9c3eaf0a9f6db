"""The guides' commands for our SITL run as written.

Each code block of docs/ that follows a ``<!-- guide: ... -->`` marker is run by bash (``-e``: the first
command that fails fails the block) in an empty directory, with ``.venv/bin`` first on PATH. The one
change made to it: the well-known ports a guide names (PX4's 14540/14580, ArduPilot's 5760) become free
ones, as tests never bind fixed ports. The marker names the files the block must leave behind (``checks
FILE ...``); every JSON one must parse. After the block a ``wait`` must return at once: a guide that leaves
its vehicle running fails here (the whole process group is killed when the time runs out).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
MARKER = re.compile(r"<!-- guide: (.*?)-->\s*```[a-z]*\n(.*?)```", re.S)
PORTS = ("14540", "14580", "5760")


def guide_blocks() -> list[tuple[str, str, list[str]]]:
    """(page:line, block, files it must write) for every marked block of docs/."""
    out = []
    for page in sorted((ROOT / "docs").rglob("*.md")):
        text = page.read_text()
        for m in MARKER.finditer(text):
            line = text[: m.start()].count("\n") + 1
            files = m.group(1).split("checks", 1)[1].split() if "checks" in m.group(1) else []
            out.append((f"{page.relative_to(ROOT)}:{line}", m.group(2), files))
    return out


def _free_port() -> int:
    """A port free for both UDP and TCP on 127.0.0.1 (the guides use one of each)."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.bind(("127.0.0.1", 0))
            port = u.getsockname()[1]
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as t:
                try:
                    t.bind(("127.0.0.1", port))
                except OSError:
                    continue
                return port


def with_free_ports(block: str) -> str:
    ports = {p: str(_free_port()) for p in PORTS}
    return re.sub(r"(?<![0-9])(%s)(?![0-9])" % "|".join(PORTS), lambda m: ports[m.group(1)], block)


def run_block(block: str, cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run one guide block with bash -e in ``cwd``; kill its process group if it outlives ``timeout``."""
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    script = f"set -e\n{with_free_ports(block)}\nwait\n"
    # files, not pipes: a process the block left running would hold a pipe open after bash has exited
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(["bash", "-c", script], cwd=cwd, env=env, stdout=out, stderr=err, text=True,
                                start_new_session=True)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # nothing it started outlives it
            except ProcessLookupError:
                pass
            proc.wait()
        out.seek(0), err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode == -signal.SIGKILL:
        pytest.fail(f"the block did not finish within {timeout:.0f} s (a process left running?)\n{stderr[-2000:]}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


BLOCKS = guide_blocks()


def test_the_guides_have_blocks_to_run():
    pages = {where.split(":")[0] for where, _, _ in BLOCKS}
    assert "docs/sitl.md" in pages, pages
    assert all(files for _, _, files in BLOCKS), "each guide block names the files it must write"


@pytest.mark.parametrize("where,block,files", BLOCKS, ids=[b[0] for b in BLOCKS])
def test_a_guide_block_runs_as_written(where, block, files, tmp_path):
    res = run_block(block, tmp_path)
    assert res.returncode == 0, f"{where}: exit {res.returncode}\n{res.stderr[-3000:]}"
    for name in files:
        f = tmp_path / name
        assert f.is_file() and f.stat().st_size > 0, f"{where}: {name} was not written\n{res.stderr[-2000:]}"
        if f.suffix == ".json":
            json.loads(f.read_text())
    summaries = [json.loads((tmp_path / n).read_text()) for n in files if n.endswith("summary.json")]
    for s in summaries:  # a companion's summary: it flew (ticks, finite tracking error)
        assert s["ticks"] > 0 and s["rms_pos"] == s["rms_pos"], s


def test_a_broken_guide_block_fails_and_a_left_vehicle_is_caught(tmp_path):
    res = run_block("uav-ctl --no-such-option\necho after", tmp_path)
    assert res.returncode != 0 and "after" not in res.stdout
    with pytest.raises(pytest.fail.Exception, match="did not finish"):
        run_block("sleep 30 &", tmp_path, timeout=2.0)
    assert with_free_ports("a 127.0.0.1:14540 b 145400 c 5760") != "a 127.0.0.1:14540 b 145400 c 5760"
    assert " 145400 " in with_free_ports("a 14540 145400 5760")
