"""A campaign's directory: its plan, its results as Parquet part files, what is done.

``DIR/campaign.json``: the campaign file's text, its name and the ids of the flights planned.
``DIR/results/part-*.parquet``: one row per finished flight; each part is written to a hidden
temporary file in the same directory and renamed into place (``os.replace``), so a crash never leaves
half a part, and readers (this module, ``pyarrow.dataset``, ``pandas.read_parquet``) never see a
temporary. A flight is done when its id is in a part; reading deduplicates by id (a flight found
twice must have the same results, else the reader refuses) and asserts that every id is then unique.
``DIR/.lock``: held while a run writes, so two runs never write the same directory.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from tools.campaign_flight import FACTOR_COLUMNS, GAME_COLUMNS, TIMING_COLUMNS
from tools.campaign_spec import LATER_FIELDS, Campaign, Flight
from tools.flight_case import GAMES

META = "campaign.json"
RESULTS = "results"


class StoreError(ValueError):
    """A campaign directory that cannot be used as asked; the message says what to do."""


def schema(metrics: tuple[str, ...]) -> pa.Schema:
    """The columns of a campaign's results, in order (``metrics``: the FlightMetrics kept)."""
    f64, i64, s = pa.float64(), pa.int64(), pa.string()
    kinds = {"controller": s, "model": s, "scenario": s, "sensors": s, "seed": i64}
    cols = [("id", s), *((c, kinds.get(c, f64)) for c in FACTOR_COLUMNS), ("duration_s", f64)]
    cols += [(m, f64) for m in metrics]
    for g in GAMES:
        cols += [(f"{g}_{c}", s if c in ("status", "reason") else i64 if c == "iterations" else f64) for c in GAME_COLUMNS]
    cols += [("error", s), ("compute_per_tick_us", f64), ("wall_s", f64), ("worker", s)]
    return pa.schema(cols)


def result_columns(table: pa.Table) -> list[str]:
    """The columns that depend only on the flight (all but the timing and the worker)."""
    return [c for c in table.column_names if c not in TIMING_COLUMNS]


@dataclass(frozen=True)
class CampaignMeta:
    """What ``DIR/campaign.json`` holds."""

    name: str
    campaign_file: str
    campaign_toml: str
    duration: float
    metrics: tuple[str, ...]
    flight_ids: tuple[str, ...]

    @classmethod
    def of(cls, camp: Campaign, path: str, flights: tuple[Flight, ...]) -> CampaignMeta:
        return cls(camp.name, path, Path(path).read_text(), camp.duration, camp.metrics, tuple(f.id for f in flights))


class CampaignDir:
    """The campaign directory ``root`` (see the module's docstring)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.results = self.root / RESULTS
        self._lock_fd: int | None = None
        self._seq = 0

    # ---------------------------------------------------------------- the plan
    def meta(self) -> CampaignMeta:
        p = self.root / META
        if not p.is_file():
            raise StoreError(f"{self.root} is not a campaign directory (no {META}); give the --out of a uav-campaign run")
        d = json.loads(p.read_text())
        return CampaignMeta(d["name"], d["campaign_file"], d["campaign_toml"], d["duration"], tuple(d["metrics"]),
                            tuple(d["flight_ids"]))

    def claim(self, meta: CampaignMeta) -> None:
        """Make ``root`` this campaign's directory (or check that it is) and lock it for writing.

        A directory that holds another campaign's plan is refused unless every flight planned now is
        in it (``--only`` a few flights of the same campaign)."""
        self.root.mkdir(parents=True, exist_ok=True)
        self.results.mkdir(exist_ok=True)
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreError(f"another uav-campaign run is writing {self.root}; wait for it to end or choose "
                             f"another --out") from None
        self._lock_fd = fd
        p = self.root / META
        if p.exists():
            old = self.meta()
            new_ids = set(meta.flight_ids) - set(old.flight_ids)
            if old.name != meta.name or old.metrics != meta.metrics or new_ids:
                self.release()
                raise StoreError(
                    f"{self.root} holds campaign {old.name!r} ({len(old.flight_ids)} flights); this plan "
                    f"({meta.name!r}) has {len(new_ids)} flights that are not in it"
                    f"{' and keeps other metrics' if old.metrics != meta.metrics else ''}: give another --out "
                    f"(flight ids are hashes of what is flown: copy {self.results} there to reuse the flights done)")
            return
        tmp = self.root / f".{META}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps({"name": meta.name, "campaign_file": meta.campaign_file,
                                   "campaign_toml": meta.campaign_toml, "duration": meta.duration,
                                   "metrics": list(meta.metrics), "flight_ids": list(meta.flight_ids)}, indent=1))
        os.replace(tmp, p)

    def release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    # ---------------------------------------------------------------- results
    def parts(self) -> list[Path]:
        """The finished part files (never a temporary)."""
        return sorted(self.results.glob("part-*.parquet")) if self.results.is_dir() else []

    def done_ids(self) -> set[str]:
        """Ids of the flights with a row in some part."""
        out: set[str] = set()
        for p in self.parts():
            out.update(pq.read_table(p, columns=["id"]).column("id").to_pylist())
        return out

    def write(self, rows: list[dict], metrics: tuple[str, ...]) -> Path | None:
        """Write ``rows`` as one new part file (temporary + fsync + os.replace); None if no rows."""
        if not rows:
            return None
        self._seq += 1
        self.results.mkdir(parents=True, exist_ok=True)
        name = f"part-{time.time_ns():020d}-{os.getpid()}-{self._seq:05d}.parquet"
        tmp, final = self.results / f".{name}.tmp", self.results / name
        table = pa.Table.from_pylist(rows, schema=schema(metrics))
        with open(tmp, "wb") as fh:
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        return final

    def read(self) -> pa.Table:
        """Every flight's row once, sorted by id (see the module's docstring on duplicates)."""
        parts = self.parts()
        if not parts:
            return schema(self.meta().metrics).empty_table()
        metrics = self.meta().metrics
        table = pa.concat_tables([upgrade(pq.read_table(p), metrics) for p in parts])
        return dedupe(table)


def upgrade(table: pa.Table, metrics: tuple[str, ...]) -> pa.Table:
    """A part written before a factor was added (:data:`tools.campaign_spec.LATER_FIELDS`) with that
    column at its default, in today's column order; any other difference is left for the reader to refuse."""
    want = schema(metrics)
    missing = [f for f in want if f.name not in table.column_names]
    if not missing or any(f.name not in LATER_FIELDS for f in missing):
        return table
    for f in missing:
        table = table.append_column(f, pa.array([LATER_FIELDS[f.name]] * table.num_rows, type=f.type))
    return table.select(want.names)


def _same(a: object, b: object) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def dedupe(table: pa.Table) -> pa.Table:
    """``table`` with each id once, sorted by id; a flight whose rows differ (but in timing) is an error."""
    ids = table.column("id").to_pylist()
    first: dict[str, int] = {}
    dup: list[int] = []
    for i, fid in enumerate(ids):
        if fid in first:
            dup.append(i)
        else:
            first[fid] = i
    if dup:
        cols = result_columns(table)
        rows = table.select(cols).to_pylist()
        for i in dup:
            a, b = rows[first[ids[i]]], rows[i]
            diff = [c for c in cols if not _same(a[c], b[c])]
            if diff:
                raise StoreError(f"flight {ids[i]} has two rows that differ in {diff}: the flight is not "
                                 f"deterministic; report it with both part files")
    keep = sorted(first.values(), key=lambda i: ids[i])
    out = table.take(pa.array(keep, type=pa.int64()))
    assert len(set(out.column("id").to_pylist())) == out.num_rows, "a flight id is still counted twice"
    return out
