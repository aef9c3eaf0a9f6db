"""Every program and subcommand runs in CI, once, at a tiny size: it exits 0 and writes what it says.

``RUNS`` is a tiny run here of each program or subcommand no other test runs; ``ELSEWHERE`` names the
test file that runs the others (it must name the program and the subcommand). The first test checks
that the two hold every program of pyproject.toml and every subcommand its ``--help`` lists, so a
program or subcommand added without a run fails here. (``uav-bench campaign`` crashed for weeks while
README quoted its figures: nothing ran it.)
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TIMEOUT = 900.0  # [s] a backstop, not a budget: a run that takes longer has hung

#: (program, subcommand or None) -> (arguments, files it must write); {d} is the run's directory
RUNS: dict[tuple[str, str | None], tuple[str, tuple[str, ...]]] = {
    ("uav-bench", "sitl"): ("sitl --seconds 0.5 --steps 301 --repeat 1 --json {d}/sitl.json", ("sitl.json",)),
    ("uav-bench", "learner"): ("learner --repeat 1 --duration 3 --json {d}/learner.json", ("learner.json",)),
    ("uav-bench", "loop"): ("loop --duration 2 --json {d}/loop.json", ("loop.json",)),
    ("uav-bench", "telemetry"): ("telemetry --duration 2 --json {d}/telemetry.json", ("telemetry.json",)),
    ("uav-bench", "campaign"): ("campaign --flights 2 --duration 1 --repeat 1 --warm 1 --pairs 2 --blocks 2 --json {d}/campaign.json",
                                ("campaign.json",)),
    ("uav-study", "plants"): ("plants --seeds 1 --scenario calm --duration 16 --jobs 2 --json {d}/plants.json", ("plants.json",)),
    ("uav-study", "policies"): ("policies --duration 3 --jobs 1 --json {d}/policies.json", ("policies.json",)),
    ("uav-study", "noise"): ("noise --scales 1 --seeds 1 --duration 3 --jobs 1 --json {d}/noise.json "
                             "--png {d}/noise.png", ("noise.json", "noise.png")),
    ("uav-study", "estimators"): ("estimators --seeds 1 --duration 50 --jobs 1 --json {d}/estimators.json",
                                  ("estimators.json",)),
    ("uav-demo", None): ("--hover 1 --out {d}", ("demo_hover.png", "demo_sitl_summary.json")),
    ("uav-conformance", "diff"): (f"diff {ROOT}/docs/conformance/px4-752ecd3d.json "
                                  f"{ROOT}/docs/conformance/uav-sitl-px4.json", ()),
}

#: (program, subcommand or None) -> the test file that runs it
ELSEWHERE: dict[tuple[str, str | None], str] = {
    ("uav-sitl", None): "tests/sitl_sim/test_e2e_client.py",
    ("uav-ctl", None): "tests/bridge/test_learner_faults_live.py",
    ("uav-fly", None): "tests/bridge/test_fly.py",
    ("uav-learn", None): "tests/controller/test_flight_learning.py",
    ("uav-compare", None): "tests/controller/test_flight_learning.py",
    ("uav-plot", None): "tests/controller/test_flight_learning.py",
    ("uav-replay", "info"): "tests/bridge/test_logs.py",
    ("uav-replay", "relearn"): "tests/bridge/test_model_free_live.py",
    ("uav-replay", "to-tlog"): "tests/bridge/test_logs.py",
    ("uav-replay", "from-tlog"): "tests/bridge/test_logs.py",
    ("uav-replay", "send"): "tests/bridge/test_logs.py",
    ("uav-replay", "truth"): "tests/tools/test_estimator_truth.py",
    ("uav-watch", None): "tests/bridge/test_zenoh.py",
    ("uav-faultproxy", None): "tests/tools/test_link_faults.py",
    ("uav-faults", None): "tests/tools/test_fault_campaign.py",
    ("uav-conformance", "record"): "tests/tools/test_conformance.py",
    ("uav-mutate", None): "tests/tools/test_mutation.py",
    ("uav-campaign", "run"): "tests/tools/test_campaign.py",
    ("uav-campaign", "status"): "tests/tools/test_campaign.py",
    ("uav-campaign", "report"): "tests/tools/test_campaign.py",
}


def _programs() -> list[str]:
    return sorted(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"])


def _subcommands(program: str) -> list[str]:
    """The subcommands ``program --help`` lists under its positional arguments ({a,b,c}); none without."""
    text = subprocess.run([str(BIN / program), "--help"], capture_output=True, text=True, timeout=120).stdout
    positional = text.split("positional arguments:", 1)[1] if "positional arguments:" in text else ""
    m = re.search(r"^\s+\{([a-z][a-z0-9,-]*)\}", positional, re.M)
    return m.group(1).split(",") if m else []


def test_every_program_and_subcommand_has_a_run():
    want = {(p, s) for p in _programs() for s in (_subcommands(p) or [None])}
    have = set(RUNS) | set(ELSEWHERE)
    assert not set(RUNS) & set(ELSEWHERE)
    assert want - have == set(), f"programs or subcommands no test runs: {sorted(want - have, key=str)}"
    assert have - want == set(), f"runs of programs or subcommands that do not exist: {sorted(have - want, key=str)}"
    for (program, sub), test in ELSEWHERE.items():
        text = (ROOT / test).read_text()
        assert program in text and (sub is None or f'"{sub}"' in text), f"{test} does not run {program} {sub or ''}"


@pytest.mark.parametrize("key", sorted(RUNS, key=str), ids=[" ".join(filter(None, k)) for k in sorted(RUNS, key=str)])
def test_a_program_runs_at_a_tiny_size_and_writes_what_it_says(key, tmp_path):
    program, _ = key
    args, files = RUNS[key]
    res = subprocess.run([str(BIN / program), *args.format(d=tmp_path).split()], capture_output=True, text=True,
                         timeout=TIMEOUT, cwd=tmp_path)
    assert res.returncode == 0, f"{program} {args}: exit {res.returncode}\n{res.stderr[-3000:]}"
    for name in files:
        path = tmp_path / name
        assert path.is_file() and path.stat().st_size > 0, f"{program} {args} did not write {name}"
        if name.endswith(".json"):
            json.loads(path.read_text())


def test_uav_bench_campaign_measures_the_engine_it_says(tmp_path):
    """The figures README quotes come from these keys: both cluster sizes flew every flight."""
    args, _ = RUNS[("uav-bench", "campaign")]
    res = subprocess.run([str(BIN / "uav-bench"), *args.format(d=tmp_path).split()], capture_output=True, text=True,
                         timeout=TIMEOUT, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    d = json.loads((tmp_path / "campaign.json").read_text())
    assert d["flights"] == 2 and [r["workers"] for r in d["rounds"][0]["local_cluster"]] == [1, 2]
    assert d["throughput_ratio_2_vs_1_workers"] > 0 and d["engine_overhead_1_worker_vs_direct"] > -1
    assert len(d["rounds"][0]["flight_in_worker_over_in_process_pairs"]) == 2 and d["warm_flights"] == 1
    assert set(d["engine_overhead_vs_flying"]) == {"1_workers", "2_workers"}
    assert "direct, in process: 2 flights" in res.stderr and "2 worker(s): 2 flights" in res.stderr
    # the block figure against the flights in process before and after the 1-worker campaign
    r = d["rounds"][0]
    assert "direct, in process, after the 1-worker campaign: 2 flights" in res.stderr
    one = next(x for x in r["local_cluster"] if x["workers"] == 1)
    mean = 0.5 * (r["direct_in_process"]["wall_s"] + r["direct_in_process_after"]["wall_s"])
    assert r["block_overhead_1_worker_vs_direct"] == pytest.approx(one["campaign_wall_s"] / mean - 1.0, rel=1e-12)
    # the throughput against the 1-worker campaign before and after the 2-worker one
    two = next(x for x in r["local_cluster"] if x["workers"] == 2)
    again = r["local_cluster_1_worker_after_2"]
    assert "1 worker(s), again: 2 flights" in res.stderr and again["workers"] == 1
    assert r["throughput_ratio_2_vs_1_workers"] == pytest.approx(
        0.5 * (one["campaign_wall_s"] + again["campaign_wall_s"]) / two["campaign_wall_s"], rel=1e-12)
    # the short campaigns, each beside the same flights in process
    blocks = r["interleaved_blocks_campaign_over_in_process"]
    assert len(blocks) == 2 and all(b > 0 for b in blocks), blocks
    assert r["block_overhead_interleaved"] == pytest.approx(sum(blocks) / 2 - 1.0, rel=1e-12)
    assert "2-flight campaign on 1 worker over the same flights in process" in res.stderr
