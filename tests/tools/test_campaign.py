"""uav-campaign: the plan is a function of the file, bad files are said clearly, and flights flown on a
real multi-process Dask cluster (a worker killed mid-campaign) or interrupted and resumed give every
flight once, with the numbers of the same flights flown directly in this process, bit for bit.

The oracle is :func:`tools.campaign_flight.fly_flight` called here, without any cluster, on the plan
of ``campaigns/tiny.toml`` (24 flights of 3 s). Every process a test starts listens on 127.0.0.1 only
(checked), uses free ports, and is stopped by its pid.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import struct
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import psutil
import pyarrow.parquet as pq
import pytest

from tools.campaign_flight import TIMING_COLUMNS, fly_flight
from tools.campaign_spec import CampaignFileError, load_campaign, parse_campaign
from tools.campaign_store import CampaignDir, StoreError

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TINY = ROOT / "campaigns" / "tiny.toml"
BLAS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
TIMEOUT = 180.0  # [s] for any one process; the tiny campaign flies in ~5 s on two cores


@pytest.fixture(scope="module")
def tiny():
    return load_campaign(TINY)


@pytest.fixture(scope="module")
def reference(tiny):
    """Each flight of the tiny plan flown directly here: id -> row."""
    return {f.id: fly_flight(f, tiny.metrics) for f in tiny.plan()}


def _bits(v: object) -> object:
    """A value as its exact bits (floats: the IEEE 754 pattern, so NaN equals NaN and -0.0 does not equal 0.0)."""
    return ("f", struct.pack("<d", v)) if isinstance(v, float) else v


def _results(rows: list[dict]) -> list[tuple]:
    return [tuple((k, _bits(v)) for k, v in sorted(r.items()) if k not in TIMING_COLUMNS)
            for r in sorted(rows, key=lambda r: r["id"])]


def _raw_ids(out: Path) -> list[str]:
    """Every id in every part file, duplicates kept (what a reader's dedupe would hide)."""
    return [i for p in sorted((out / "results").glob("part-*.parquet")) for i in pq.read_table(p).column("id").to_pylist()]


def _wait_parts(out: Path, n: int, proc: subprocess.Popen, timeout: float = TIMEOUT) -> None:
    t0 = time.monotonic()
    while len(list((out / "results").glob("part-*.parquet"))) < n:
        assert proc.poll() is None, f"uav-campaign ended ({proc.returncode}) before {n} part files were written"
        assert time.monotonic() - t0 < timeout, f"no {n} part files within {timeout:g} s"
        time.sleep(0.05)


def _listening(procs: list[psutil.Process]) -> list[str]:
    """Addresses that any of ``procs`` (and their children) listens on beyond 127.0.0.1."""
    bad = []
    for p in procs:
        try:
            family = [p, *p.children(recursive=True)]
        except psutil.NoSuchProcess:
            continue
        for q in family:
            try:
                conns = q.net_connections(kind="inet")
            except psutil.NoSuchProcess:
                continue
            bad += [f"{q.pid} {c.laddr}" for c in conns if c.status == psutil.CONN_LISTEN and c.laddr.ip != "127.0.0.1"]
    return bad


def _stop(procs: list[subprocess.Popen]) -> None:
    """Stop each process we started and every child of it, by pid (SIGTERM, then SIGKILL)."""
    family: list[psutil.Process] = []
    for p in procs:
        try:
            family += psutil.Process(p.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            pass
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)
    for c in family:
        try:
            c.kill()
        except psutil.NoSuchProcess:
            pass


# ---------------------------------------------------------------------------------- the plan and its file

def _parse(text: str, src: str = "c.toml"):
    return parse_campaign(tomllib.loads(text), src)


def test_the_plan_is_a_function_of_the_file_and_flight_ids_are_stable(tiny):
    plan = tiny.plan()
    assert len(plan) == 24 == len({f.id for f in plan})
    assert plan == load_campaign(TINY).plan()
    # the same campaign written another way (tables and keys in another order, defaults spelt out)
    same = _parse("""
        [factors]
        seed = [0, 1]
        drag_rot_scale = [1.5]
        inertia_scale = {uniform = [0.8, 1.2]}
        mass_scale = {uniform = [0.8, 1.2]}
        model = ["paper", "rigid"]
        sensors = ["none", "ekf-good"]
        controller = ["r3f2-irl-ff", "gare-hinf", "pid"]
        scenario = "paper"
        [campaign]
        metrics = ["J1", "J2", "rms_pos", "max_pos", "rms_yaw"]
        duration = 3
        name = "tiny"
    """)
    assert {f.id: f.case for f in same.plan()} == {f.id: f.case for f in plan}
    # one more seed: every flight planned before is still planned, with the same draws
    text = TINY.read_text().replace("count = 2", "count = 3").replace("flights = 24", "flights = 36")
    more = {f.id: f.case for f in _parse(text).plan()}
    assert len(more) == 36 and all(more[f.id] == f.case for f in plan)
    # a draw is a function of the seed (the same plant for every controller, sensor preset, plant model)
    for s in (0, 1):
        assert len({(f.case.mass_scale, f.case.inertia_scale) for f in plan if f.case.seed == s}) == 1
    draws = {f.case.seed: (f.case.mass_scale, f.case.inertia_scale) for f in plan}
    assert draws[0] != draws[1] and all(0.8 <= x <= 1.2 for d in draws.values() for x in d) and len(set(draws[0])) == 2
    # anything that changes the flight changes its id
    longer = _parse(TINY.read_text().replace("duration = 3.0", "duration = 4.0")).plan()
    assert not {f.id for f in longer} & {f.id for f in plan}


def test_the_disturbance_scale_multiplies_the_paper_disturbance_and_keeps_the_old_ids(tmp_path, tiny):
    import numpy as np
    import pyarrow as pa

    from tools.campaign_spec import flight_id
    from tools.campaign_store import CampaignMeta, schema
    from tools.flight_case import FlightCase, fly_case

    # ids planned before the factor existed are unchanged when it is left at 1 (the hash of the old fields)
    assert {f.id for f in tiny.plan()} == {f.id for f in load_campaign(TINY).plan()}
    assert flight_id(FlightCase("pid", 3.0)) == flight_id(FlightCase("pid", 3.0, disturbance_scale=1.0))
    assert flight_id(FlightCase("pid", 3.0)) != flight_id(FlightCase("pid", 3.0, disturbance_scale=2.0))
    # the flights: 0 x the paper's a(t) is the calm scenario to the bit; 2 x it is not the 1 x flight
    cases = {k: fly_case(FlightCase("pid", 20.0, scenario=sc, disturbance_scale=a)).log
             for k, (sc, a) in {"calm": ("calm", 1.0), "zero": ("paper", 0.0), "one": ("paper", 1.0),
                                "two": ("paper", 2.0)}.items()}
    assert np.array_equal(cases["calm"].position, cases["zero"].position)
    t = cases["one"].t
    on = (t >= 18.75) & (t <= 20.0)  # the first window (SPEC §3: T/8 to T/6)
    off = [np.linalg.norm(cases[k].position[on] - cases["calm"].position[on], axis=1).max() for k in ("one", "two")]
    assert 0 < off[0] < off[1], off
    assert np.array_equal(cases["one"].position[~on], cases["two"].position[~on])
    # a part file written before the factor existed is read with the factor at its default
    store = CampaignDir(tmp_path)
    store.claim(CampaignMeta.of(tiny, str(TINY), tiny.plan()))
    f = tiny.plan()[0]
    row = fly_flight(f, tiny.metrics)
    old = pa.Table.from_pylist([row], schema=schema(tiny.metrics)).drop_columns(["disturbance_scale"])
    pq.write_table(old, store.results / "part-0-old.parquet")
    assert store.read().to_pylist() == [row]
    store.release()


GOOD = '[campaign]\nname = "c"\nduration = 2\n[factors]\ncontroller = "pid"\n'


@pytest.mark.parametrize("text, needles", [
    (GOOD + "mas_scale = [1.0]\n", ["unknown factor 'mas_scale'", "the factors are", "mass_scale"]),
    (GOOD + "disturbance = [0, 1, 2]\n", ["disturbance is not a factor", "disturbance_scale = [0.0, 1.0, 2.0]"]),
    (GOOD + "disturbance_scale = [1, -0.5]\n", ["disturbance_scale = -0.5", "finite number >= 0"]),
    (GOOD + "disturbance_scale = {uniform = [-1, 2]}\n", ["0 <= LOW < HIGH"]),
    (GOOD + 'scenario = ["paper", "calm"]\ndisturbance_scale = [0.5, 1]\n', ['scenario "calm" has none',
                                                                          "disturbance_scale = 0.0"]),
    (GOOD.replace('"pid"', '["pid", "r3f2"]'), ["controller = 'r3f2' is not one of", "r3f2-irl-ff", "r3f2-irl/mf"]),
    (GOOD + "mass_scale = [1.0, -0.2]\n", ["mass_scale = -0.2", "finite number > 0"]),
    (GOOD + 'sensors = ["ekf-bad"]\n', ["sensors = 'ekf-bad' is not one of", "ekf-typical"]),
    (GOOD + 'model = "quad"\n', ["model = 'quad'", "paper, rigid"]),
    (GOOD + "inertia_scale = {uniform = [1.4, 0.6]}\n", ["0 < LOW < HIGH"]),
    (GOOD + "inertia_scale = {beta = [1, 2]}\n", ["{uniform = [LOW, HIGH]}", "{normal = [MEAN, SD]}"]),
    (GOOD + 'sensors = {uniform = [0, 1]}\n', ["only the scales", "can be drawn"]),
    (GOOD + "mass_scale = {normal = [0.1, 1.0]}\nseed = {count = 50}\n", ["drew", "narrow the distribution"]),
    (GOOD + "seed = [0, 0]\n", ["seed lists a value twice"]),
    (GOOD + "seed = {count = 0}\n", ["count >= 1"]),
    (GOOD + "mass_scale = []\n", ["empty list"]),
    (GOOD.replace("duration = 2", "duration = 2\nflights = 5") + "seed = {count = 4}\n",
     ["the factors make 4 flights (4 seed)", "flights = 5"]),
    (GOOD.replace("duration = 2", "duration = 2\nmetrics = [\"J3\"]"), ["metrics: unknown ['J3']", "rms_pos"]),
    (GOOD.replace("duration = 2", "duration = -1"), ["duration = -1", "> 0"]),
    (GOOD.replace("duration = 2", "duration = 2\nworkers = 4"), ["unknown key(s) ['workers']", "sample_seed"]),
    ('[campaign]\nname = "c"\nduration = 2\n[factors]\nseed = [1]\n', ["controller: name the controller(s)"]),
    ('[campaign]\nname = "c"\nduration = 2\n', ["needs a [campaign] table", "[factors]"]),
])
def test_a_bad_campaign_file_is_refused_with_what_to_do(text, needles):
    with pytest.raises(CampaignFileError) as err:
        _parse(text).plan()
    msg = str(err.value)
    assert msg.startswith("c.toml: ")
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"


def test_the_cli_says_a_bad_file_or_directory_in_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD + "mas_scale = [1.0]\n")
    cases = [(["run", str(bad), "--out", str(tmp_path / "o")], [str(bad), "unknown factor 'mas_scale'"]),
             (["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")], ["cannot read campaign file", "nope.toml"]),
             (["status", str(tmp_path)], ["not a campaign directory", "--out"]),
             (["run", str(TINY), "--out", str(tmp_path / "o"), "--only", "123456789abc"], ["--only", "not a flight of"])]
    for args, needles in cases:
        res = subprocess.run([str(BIN / "uav-campaign"), *args], capture_output=True, text=True, timeout=TIMEOUT)
        last = res.stderr.strip().splitlines()[-1]
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert last.startswith("uav-campaign: error: ") and all(n in last for n in needles), last
    assert not (tmp_path / "o").exists()  # nothing was started for a bad --only


def test_a_flight_found_twice_counts_once_and_a_disagreeing_twin_is_refused(tmp_path, tiny, reference):
    from tools.campaign_store import CampaignMeta

    flights = tiny.plan()[:3]
    store = CampaignDir(tmp_path)
    store.claim(CampaignMeta.of(tiny, str(TINY), tiny.plan()))
    rows = [reference[f.id] for f in flights]
    store.write(rows, tiny.metrics)
    store.write(rows[1:], tiny.metrics)  # e.g. two runs that both finished these
    table = store.read()
    assert table.column("id").to_pylist() == sorted(f.id for f in flights)
    assert _results(table.to_pylist()) == _results(rows)
    store.write([dict(rows[0], J1=rows[0]["J1"] + 1e-12)], tiny.metrics)
    with pytest.raises(StoreError, match="not deterministic"):
        store.read()
    store.release()


# ---------------------------------------------------------------------------------- real clusters

def test_a_real_cluster_that_loses_a_worker_flies_every_flight_once_as_in_process(tmp_path, tiny, reference):
    env = {**os.environ, **BLAS}
    sfile, out = tmp_path / "scheduler.json", tmp_path / "out"
    loop = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen([str(BIN / "dask"), "scheduler", "--port", "0", "--scheduler-file", str(sfile), *loop],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        t0 = time.monotonic()
        while not sfile.exists() or not sfile.read_text().strip():
            assert procs[0].poll() is None and time.monotonic() - t0 < TIMEOUT, "the scheduler did not start"
            time.sleep(0.1)
        address = json.loads(sfile.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           *loop], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=TIMEOUT)
            pids = client.run(os.getpid)  # worker address -> pid of the worker process (its nanny's child)
        by_nanny = {psutil.Process(pid).parent().pid: (a, pid) for a, pid in pids.items()}
        victim_addr, victim_pid = by_nanny[procs[1].pid]
        survivor = by_nanny[procs[2].pid][0]
        run = subprocess.Popen([str(BIN / "uav-campaign"), "run", str(TINY), "--out", str(out), "--scheduler", address,
                                "--part-rows", "2"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        procs.append(run)
        _wait_parts(out, 2, run)
        assert not _listening([psutil.Process(p.pid) for p in procs])
        os.kill(victim_pid, signal.SIGKILL)  # the worker process, then its nanny: the machine is gone
        os.kill(procs[1].pid, signal.SIGKILL)
        _, err = run.communicate(timeout=TIMEOUT)
        assert run.returncode == 0, err
    finally:
        _stop(procs)
    ids = _raw_ids(out)
    assert sorted(ids) == sorted(reference), "a flight is missing or counted twice"
    rows = CampaignDir(out).read().to_pylist()
    assert _results(rows) == _results(list(reference.values()))
    seen = {r["worker"] for r in rows}
    assert survivor in seen and seen <= {victim_addr, survivor}


def test_an_interrupted_campaign_resumes_to_the_uninterrupted_results(tmp_path, tiny, reference):
    out = tmp_path / "out"
    cmd = [str(BIN / "uav-campaign"), "run", str(TINY), "--out", str(out), "--workers", "2", "--part-rows", "2"]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_parts(out, 3, first)
        family = psutil.Process(first.pid).children(recursive=True)
        assert family and not _listening([psutil.Process(first.pid)])
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=TIMEOUT)
    finally:
        _stop([first])
    assert first.returncode == 130, err
    assert "run the same command again" in err.strip().splitlines()[-1]
    _, alive = psutil.wait_procs(family, timeout=10)  # the workers (and multiprocessing's resource tracker)
    assert not alive, f"outlived the run: {[' '.join(c.cmdline())[:120] for c in alive]}"
    partial = _raw_ids(out)
    assert 6 <= len(partial) < len(reference) and len(set(partial)) == len(partial)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT)
    assert res.returncode == 0, res.stderr
    assert f"{len(partial)} flights done before, {len(reference) - len(partial)} flown now" in res.stderr
    ids = _raw_ids(out)
    assert sorted(ids) == sorted(reference), "a flight is missing or counted twice"
    assert _results(CampaignDir(out).read().to_pylist()) == _results(list(reference.values()))
    status = subprocess.run([str(BIN / "uav-campaign"), "status", str(out)], capture_output=True, text=True,
                            timeout=TIMEOUT)
    assert "24/24 flights done, 0 to fly, 0 failed" in status.stdout
    # the report, and the command it gives to fly the worst flight again, as written
    rep = subprocess.run([str(BIN / "uav-campaign"), "report", str(out), "--worst", "3"], capture_output=True,
                         text=True, timeout=TIMEOUT)
    assert rep.returncode == 0, rep.stderr
    page = (out / "report" / "report.md").read_text()
    assert (out / "report" / "distributions.png").stat().st_size > 10_000
    worst = max(reference.values(), key=lambda r: r["J1"])
    cmd = next(line.split("`")[1] for line in page.splitlines() if line.startswith(f"| {worst['id']} |"))
    assert cmd.startswith("uav-campaign run ") and f"--only {worst['id']}" in cmd
    again = subprocess.run([str(BIN / "uav-campaign"), *shlex.split(cmd)[1:]], capture_output=True, text=True,
                           timeout=TIMEOUT)
    assert again.returncode == 0, again.stderr
    assert _results([json.loads(again.stdout)]) == _results([worst])


def test_progress_on_a_pipe_is_a_line_every_tenth():
    import io

    from tools.campaign_run import Progress

    buf = io.StringIO()
    p = Progress(total=45, skipped=5, stream=buf)
    for k in range(1, 41):
        p.update(k, 0)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 10 and lines[-1].startswith("uav-campaign: 45/45 flights, 5 done before")
    assert "\r" not in buf.getvalue() and all("flights/min, ETA" in x for x in lines)


def test_a_local_cluster_starts_its_workers_without_dasks_memory_trim():
    """Dask's nanny starts a worker with MALLOC_TRIM_THRESHOLD_=65536, under which a flight ran 8-10 % slower
    (tools/campaign_run.py); our LocalCluster leaves it unset, and keeps BLAS to one thread per flight."""
    import dask
    import distributed  # noqa: F401 - its configuration is Dask's once imported

    from tools.campaign_run import BLAS_ENV, EngineConfig, client_for, worker_environ

    assert dask.config.get("distributed.nanny.pre-spawn-environ")["MALLOC_TRIM_THRESHOLD_"]  # Dask's default sets it
    assert "MALLOC_TRIM_THRESHOLD_" not in os.environ
    with client_for(EngineConfig(workers=1)) as client:
        envs = list(client.run(worker_environ, ("MALLOC_TRIM_THRESHOLD_", *BLAS_ENV)).values())
    assert envs == [{"MALLOC_TRIM_THRESHOLD_": None, **BLAS_ENV}], envs
