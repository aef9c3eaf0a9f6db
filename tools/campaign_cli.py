"""``uav-campaign``: thousands of seeded in-process flights (uav-compare's flight) on Dask distributed.

``uav-campaign run CAMPAIGN.toml --out DIR`` flies the plan of a campaign file (docs/campaigns.md) on a
local cluster or an existing one, writing one Parquet row per flight as flights finish; run it again
to resume (flights done are skipped). ``uav-campaign status DIR`` says how far it is;
``uav-campaign report DIR`` writes a Markdown report with plots.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from collections import Counter
from pathlib import Path

from tools.cli_errors import FAILED, INPUT_ERRORS, count, fail

PROG = "uav-campaign"
INTERRUPTED = 130


def _sigterm(signum, frame):  # noqa: ANN001, ANN202 - stop as Ctrl-C does: write what is done, then exit
    raise KeyboardInterrupt


def cmd_run(args: argparse.Namespace) -> int:
    from tools.campaign_run import EngineConfig, client_for, run_campaign
    from tools.campaign_spec import load_campaign
    from tools.campaign_store import CampaignDir, CampaignMeta

    camp = load_campaign(args.campaign)
    flights = camp.plan()
    if args.only:
        wanted = [x.strip() for x in args.only.split(",") if x.strip()]
        ids = {f.id for f in flights}
        unknown = [x for x in wanted if x not in ids]
        if unknown:
            raise ValueError(f"--only: {', '.join(unknown)} is not a flight of {args.campaign}; "
                             f"`uav-campaign report DIR` lists the ids")
        flights = tuple(f for f in flights if f.id in set(wanted))
    if args.dry_run:
        for f in flights:
            print(json.dumps({"id": f.id, **f.factors, "duration_s": f.case.duration}))
        print(f"{PROG}: {camp.name}: {len(flights)} flights of {camp.duration:g} s", file=sys.stderr)
        return 0
    store = CampaignDir(args.out)
    store.claim(CampaignMeta.of(camp, args.campaign, flights))
    cfg = EngineConfig(workers=args.workers, scheduler=args.scheduler, scheduler_file=args.scheduler_file,
                       part_rows=args.part_rows)
    signal.signal(signal.SIGTERM, _sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even if started with SIGINT ignored (a shell's &)
    try:
        with client_for(cfg) as client:
            out = run_campaign(store, flights, camp.metrics, client, cfg)
    except KeyboardInterrupt:
        done = len(store.done_ids() & {f.id for f in flights})
        print(f"\n{PROG}: interrupted: {done}/{len(flights)} flights are in {store.results}; run the same "
              f"command again to fly the rest", file=sys.stderr, flush=True)
        return INTERRUPTED
    finally:
        store.release()
    print(f"{PROG}: {camp.name}: {out.skipped} flights done before, {out.flown} flown now on {out.workers} "
          f"worker(s) in {out.wall_s:.1f} s ({out.failed} failed); results in {store.results}", file=sys.stderr)
    if args.only:
        by_id = {r["id"]: r for r in store.read().to_pylist()}
        for f in flights:
            print(json.dumps(by_id.get(f.id)))
    if out.lost:
        for line in out.lost[:10]:
            print(f"{PROG}: not finished: {line}", file=sys.stderr)
        return fail(PROG, f"{len(out.lost)} flights did not finish (workers lost); run the same command again "
                          f"to fly them", FAILED)
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from tools.campaign_store import CampaignDir

    store = CampaignDir(args.dir)
    meta = store.meta()
    table = store.read()
    rows = table.select(["id", "controller", "error"]).to_pylist()
    planned = set(meta.flight_ids)
    done = [r for r in rows if r["id"] in planned]
    failed = sum(r["error"] is not None for r in done)
    print(f"campaign {meta.name} ({meta.campaign_file}): {len(done)}/{len(planned)} flights done, "
          f"{len(planned) - len(done)} to fly, {failed} failed")
    print(f"  results: {store.results} ({len(store.parts())} part files, {table.num_rows} rows)")
    by = Counter(r["controller"] for r in done)
    if by:
        print("  done by controller: " + ", ".join(f"{k} {v}" for k, v in sorted(by.items())))
    if len(done) < len(planned):
        print(f"  to resume: uav-campaign run {meta.campaign_file} --out {args.dir}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from tools.campaign_report import write_report
    from tools.campaign_store import CampaignDir

    store = CampaignDir(args.dir)
    out = Path(args.out) if args.out else store.root / "report"
    path = write_report(store, out, worst=args.worst, campaign_dir=args.dir)
    print(f"{PROG}: report in {path}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run", help="fly a campaign file's flights (skipping those done), writing Parquet rows")
    r.add_argument("campaign", metavar="CAMPAIGN.toml")
    r.add_argument("--out", required=False, metavar="DIR", help="the campaign directory (results, plan)")
    where = r.add_mutually_exclusive_group()
    where.add_argument("--workers", type=count, help="local cluster: worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    where.add_argument("--scheduler-file", metavar="FILE", help="an existing Dask scheduler's --scheduler-file")
    r.add_argument("--only", metavar="ID[,ID]", help="fly only these flights (ids from status/report); prints their rows")
    r.add_argument("--part-rows", type=count, default=100, help="rows per Parquet part file at most (default 100)")
    r.add_argument("--dry-run", action="store_true", help="print the plan (one JSON line per flight) and stop")
    s = sub.add_parser("status", help="flights done and to fly")
    s.add_argument("dir", metavar="DIR")
    rep = sub.add_parser("report", help="Markdown report and PNG plots of a campaign's results")
    rep.add_argument("dir", metavar="DIR")
    rep.add_argument("--out", metavar="REPORT_DIR", help="where to write report.md and the plots (default DIR/report)")
    rep.add_argument("--worst", type=count, default=10, help="worst flights listed (default 10)")
    args = p.parse_args(argv)
    if args.what == "run" and not args.dry_run and not args.out:
        p.error("run: --out DIR is required (the campaign directory); --dry-run only prints the plan")
    try:
        return {"run": cmd_run, "status": cmd_status, "report": cmd_report}[args.what](args)
    except BrokenPipeError:  # stdout's reader left (`| head`): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except INPUT_ERRORS as exc:
        return fail(PROG, exc)


if __name__ == "__main__":
    raise SystemExit(main())
