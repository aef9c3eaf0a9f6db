"""The campaign engine: flights as tasks on Dask distributed, results written as they finish.

The only module that knows Dask. Each flight is one task, ``tools.campaign_flight.fly_flight``, with
the key ``flight-ID`` (so a resubmitted flight is the same task); finished rows are collected with
``as_completed`` and written in batches of part files (:class:`tools.campaign_store.CampaignDir`).
The cluster is an embedded ``LocalCluster`` on 127.0.0.1 (one single-threaded worker process per
core, no dashboard) or an existing scheduler. A worker that dies takes its running flight with it;
the scheduler runs that flight again elsewhere and the client receives each result once.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TextIO

from tools.campaign_flight import fly_flight
from tools.campaign_spec import Flight
from tools.campaign_store import CampaignDir

BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
HOST = "127.0.0.1"  # nothing of ours listens or sends beyond the loopback
# What a cluster does while its workers fly costs their flights: the worker's statistical profiler samples
# the flight's thread every 10 ms (taking the GIL), and every process wakes 50 times a second for its event
# loop's tick, 10 times for the memory monitor and twice for the system monitor. A flight is one long
# pure-Python task, so the profiler is off and the rest slowed: an idle 1-worker cluster used 6.6 % of a core
# (0.9 % so) and made the flights beside it 15-20 % slower on this project's 2-core VM. Remote workers:
# DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False, DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL=1s, and so on.
# And the nanny starts its workers with MALLOC_TRIM_THRESHOLD_=65536 (distributed.nanny.pre-spawn-environ), so
# that glibc gives freed memory back at once: a flight, which allocates small arrays at every tick, ran 8-10 %
# slower with it (three alternating pairs of 6 flights of 30 s in process, 2026-12-25: 1.096, 1.105, 1.083;
# the same as a flight in the worker over the same flight beside it, 1.094). A flight's memory is a few MB, so
# the variable is left unset (None unsets it; one set in the shell still reaches the workers).
LOCAL_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                "distributed.worker.memory.monitor-interval": "1s", "distributed.admin.system-monitor.interval": "5s",
                "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


@dataclass(frozen=True)
class EngineConfig:
    """Where the flights run: ``scheduler`` (``tcp://HOST:PORT``) or ``scheduler_file`` of an existing
    cluster, else a LocalCluster of ``workers`` processes (None: one per core). ``part_rows``: rows per
    part file at most; ``part_seconds`` [s]: a part is written at least this often while flights finish;
    ``worker_timeout`` [s]: how long to wait for a first worker of an existing cluster."""

    workers: int | None = None
    scheduler: str | None = None
    scheduler_file: str | None = None
    part_rows: int = 100
    part_seconds: float = 10.0
    worker_timeout: float = 60.0


@dataclass
class RunOutcome:
    """What one run did: flights flown now (a failed flight is a row too, counted in ``failed``),
    skipped (done before), and those the engine could not finish (flown again on the next run)."""

    planned: int
    skipped: int
    flown: int = 0
    failed: int = 0
    lost: list[str] = field(default_factory=list)  # "ID: why" for each
    wall_s: float = 0.0
    workers: int = 0


def _probe() -> dict:
    """Run on each worker: it can import the project, and its BLAS threads."""
    import tools.campaign_flight  # noqa: F401 - the import is the check

    return {k: os.environ.get(k) for k in BLAS_ENV}


def worker_environ(names: tuple[str, ...]) -> dict:
    """Run on a worker: those of its environment variables (None: not set)."""
    return {k: os.environ.get(k) for k in names}


@contextmanager
def client_for(cfg: EngineConfig) -> Iterator[object]:
    """A connected ``distributed.Client`` (and the LocalCluster it owns, if any), closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    cluster = None
    if cfg.scheduler or cfg.scheduler_file:
        try:
            client = Client(cfg.scheduler, scheduler_file=cfg.scheduler_file, timeout="20s")
        except (OSError, TimeoutError) as exc:
            where = cfg.scheduler or f"the scheduler of {cfg.scheduler_file}"
            raise OSError(f"cannot reach {where} ({exc}); start one with `dask scheduler --host 127.0.0.1`, or "
                          f"leave out --scheduler to fly on a local cluster") from None
    else:
        n = cfg.workers or os.cpu_count() or 1
        with dask.config.set(LOCAL_CONFIG):  # the nannies hand this configuration to their workers
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host=HOST,
                                   dashboard_address=None, env=dict(BLAS_ENV), silence_logs=40)
        client = Client(cluster)
    pids: list[int] = []
    try:
        try:
            client.wait_for_workers(1, timeout=cfg.worker_timeout)
        except TimeoutError:
            raise OSError(f"no worker joined {client.scheduler.address} within {cfg.worker_timeout:g} s; start one "
                          f"with `dask worker {client.scheduler.address} --nthreads 1`") from None
        try:
            envs = client.run(_probe)
        except ImportError as exc:
            raise OSError(f"a worker cannot import uav-games ({exc}); install the project on every worker "
                          f"(pip install -e PATH)") from None
        multi = [a for a, env in envs.items() if any(v != "1" for v in env.values())]
        if multi:
            print(f"uav-campaign: warning: {len(multi)} worker(s) without OMP_NUM_THREADS=OPENBLAS_NUM_THREADS="
                  f"MKL_NUM_THREADS=1 (e.g. {multi[0]}): BLAS may use several threads per flight", file=sys.stderr)
        if cluster is not None:
            pids = list(client.run(os.getpid).values())
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
            _reap(pids)


def _reap(pids: list[int], timeout: float = 10.0) -> None:
    """Wait for our LocalCluster's worker processes to end (they are stopped by then), else kill them."""
    import psutil  # a dependency of distributed

    procs = []
    for pid in pids:
        try:
            procs.append(psutil.Process(pid))
        except psutil.NoSuchProcess:
            pass
    _, alive = psutil.wait_procs(procs, timeout=timeout)
    for p in alive:
        p.kill()


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"


class Progress:
    """``done/total``, rate [flights/min] and ETA on ``stream``: a carriage-return line on a terminal,
    else a line every ~10 % of the flights of this run."""

    def __init__(self, total: int, skipped: int, stream: TextIO = sys.stderr) -> None:
        self.total, self.skipped, self.stream = total, skipped, stream
        self.tty = stream.isatty()
        self.t0 = time.perf_counter()
        self._next = 0.1

    def line(self, flown: int, failed: int) -> str:
        todo = self.total - self.skipped
        elapsed = time.perf_counter() - self.t0
        rate = flown / elapsed * 60.0 if elapsed > 0 else 0.0
        eta = (todo - flown) / (rate / 60.0) if rate > 0 else float("nan")
        parts = [f"{self.skipped + flown}/{self.total} flights"]
        if self.skipped:
            parts.append(f"{self.skipped} done before")
        if failed:
            parts.append(f"{failed} failed")
        parts.append(f"{rate:.1f} flights/min")
        parts.append(f"ETA {_clock(eta)}" if eta == eta else "ETA -")
        return "uav-campaign: " + ", ".join(parts)

    def update(self, flown: int, failed: int) -> None:
        todo = max(self.total - self.skipped, 1)
        if self.tty:
            print("\r" + self.line(flown, failed).ljust(79), end="", file=self.stream, flush=True)
        elif flown / todo >= self._next or flown == todo:
            print(self.line(flown, failed), file=self.stream, flush=True)
            while self._next <= flown / todo:
                self._next += 0.1

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


def run_campaign(store: CampaignDir, flights: tuple[Flight, ...], metrics: tuple[str, ...], client,  # noqa: ANN001
                 cfg: EngineConfig = EngineConfig(), progress_to: TextIO | None = sys.stderr) -> RunOutcome:
    """Fly the flights of ``flights`` not yet in ``store`` on ``client``'s cluster, writing rows as they
    finish, with a :class:`Progress` line on ``progress_to`` (None: none). Interrupted
    (KeyboardInterrupt), it writes what has finished before it re-raises."""
    from distributed import as_completed

    done = store.done_ids()
    todo = [f for f in flights if f.id not in done]
    out = RunOutcome(planned=len(flights), skipped=len(flights) - len(todo),
                     workers=len(client.scheduler_info()["workers"]))
    progress = Progress(len(flights), out.skipped, progress_to or open(os.devnull, "w"))
    t0 = time.perf_counter()
    pending: list[dict] = []
    last_write = time.monotonic()
    try:
        if not todo:
            return out
        futures = client.map(fly_flight, todo, [metrics] * len(todo), key=[f"flight-{f.id}" for f in todo])
        by_key = {fut.key: f.id for fut, f in zip(futures, todo)}
        for fut in as_completed(futures):
            if fut.status == "finished":
                row = fut.result()
                pending.append(row)
                out.flown += 1
                out.failed += row["error"] is not None
            else:
                out.lost.append(f"{by_key[fut.key]}: {fut.exception()!r}")
            fut.release()
            del fut
            progress.update(out.flown, out.failed)
            if len(pending) >= cfg.part_rows or time.monotonic() - last_write >= cfg.part_seconds:
                store.write(pending, metrics)
                pending, last_write = [], time.monotonic()
        del futures
    finally:
        store.write(pending, metrics)
        progress.close()
        out.wall_s = time.perf_counter() - t0
    return out
