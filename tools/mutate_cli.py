"""``uav-mutate``: the mutation pass (tools/mutation.py) — each guarded behaviour broken on purpose in a
copy of the source, the tests that guard it run against the copy, one Markdown table of what caught
what. Exit 0 only if every mutation was caught.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path

from tools.cli_errors import check_writable, count, positive


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-mutate", description=__doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("--only", metavar="NAME[,NAME]", help="run these mutations (default: all; --list names them)")
    p.add_argument("--list", action="store_true", help="list the mutations and the tests named for each, and exit")
    p.add_argument("--baseline", action="store_true",
                   help="first run the named tests on the unmutated copy (they must pass)")
    p.add_argument("--jobs", type=count, default=1, metavar="N", help="mutations run at once (default 1)")
    p.add_argument("--timeout", type=positive, default=900.0, metavar="S", help="per mutation (default 900 s)")
    p.add_argument("--json", metavar="FILE", help="write every result (with pytest's last lines where not caught)")
    args = p.parse_args(argv)
    from tools import mutation

    try:
        chosen = mutation.by_name(args.only.split(",") if args.only else None)
    except mutation.MutationError as exc:
        print(f"uav-mutate: {exc}", file=sys.stderr)
        return 2
    if args.list:
        for m in chosen:
            print(f"{m.name:20s} {m.breaks}\n{'':20s} {m.path}; tests: {', '.join(m.tests)}")
        return 0
    if args.json:
        check_writable(args.json, "--json", make_dirs=True)
    say = lambda text: print(f"uav-mutate: {text}", file=sys.stderr, flush=True)  # noqa: E731
    if args.baseline:
        tests = tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        say(f"baseline: {len(tests)} test files/ids on the unmutated copy")
        base = mutation.run_one(None, tests, args.timeout)
        if base.verdict != "survived":
            print(f"uav-mutate: the tests do not pass unmutated ({base.verdict}): {base.failed}\n{base.tail}",
                  file=sys.stderr)
            return 1
    tracked = set(mutation.source_files())
    try:
        for m in chosen:  # every mutation must apply before anything runs
            m.mutated()
            if m.path not in tracked:
                raise mutation.MutationError(f"mutation {m.name}: {m.path} is not tracked by git, and the copy holds "
                                             "tracked files only: git add it first")
    except mutation.MutationError as exc:
        print(f"uav-mutate: {exc}", file=sys.stderr)
        return 2
    results: list = [None] * len(chosen)

    def job(i: int) -> None:
        m = chosen[i]
        r = mutation.run_one(m, m.tests, args.timeout)
        results[i] = r
        say(f"{m.name}: {r.verdict}" + (f" by {', '.join(r.failed)}" if r.failed else "") + f" ({r.wall_s:.0f} s)")

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        list(pool.map(job, range(len(chosen))))
    print(mutation.table(results))
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(r) for r in results], indent=1) + "\n")
    missed = [r for r in results if r.verdict != "caught"]
    for r in missed:
        print(f"\nuav-mutate: {r.name} {r.verdict}:\n{r.tail}", file=sys.stderr)
    return 1 if missed else 0
