"""``uav-replay``: flight logs (MCAP) — ``info`` (duration, channels, counts, summary costs) and
``--recover IN OUT`` (a log cut short by a killed process: everything up to its last chunk)."""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path


def info(path: str) -> dict:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        counts: Counter = Counter()
        t_min = t_max = None
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            channels = {c.id: c.topic for c in summary.channels.values()}
            for cid, n in st.channel_message_counts.items():
                counts[channels.get(cid, str(cid))] = n
            t_min, t_max = st.message_start_time, st.message_end_time
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return {"file": path, "duration_s": (t_max - t_min) / 1e9 if t_min is not None else None,
            "messages": sum(counts.values()), "channels": dict(sorted(counts.items())), "metadata": meta}


def recover(src: str, dst: str) -> dict:
    """Copy every message readable from ``src`` (possibly truncated) into a well-formed ``dst``."""
    from mcap.reader import NonSeekingReader
    from mcap.writer import Writer

    n = 0
    schemas, channels = {}, {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout, enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library="uav-games recover")
        reader = NonSeekingReader(fin, validate_crcs=True)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                              schemas.get(channel.schema_id, 0), dict(channel.metadata))
                w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                              message.sequence)
                n += 1
        except Exception as exc:  # noqa: BLE001 - the end of a truncated file is expected here
            reason = f"{type(exc).__name__}: stopped at the first damaged or missing record"
        else:
            reason = "complete"
        w.add_metadata("recovered", {"from": str(src), "messages": str(n), "end": reason})
        w.finish()
    return {"recovered_messages": n, "end": reason, "out": dst}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uav-replay", description=__doc__.splitlines()[0])
    p.add_argument("--recover", nargs=2, metavar=("IN", "OUT"), help="recover a truncated log into OUT")
    sub = p.add_subparsers(dest="cmd")
    i = sub.add_parser("info", help="duration, channels, message counts, summary")
    i.add_argument("log")
    i.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        if args.recover:
            res = recover(*args.recover)
            print(f"uav-replay: recovered {res['recovered_messages']} messages into {res['out']} ({res['end']})")
            return 0
        if args.cmd == "info":
            d = info(args.log)
            if args.json:
                print(json.dumps(d, indent=1))
            else:
                print(f"{d['file']}: {d['duration_s']:.1f} s, {d['messages']} messages")
                for topic, n in d["channels"].items():
                    print(f"  {n:8d}  {topic}")
                s = d["metadata"].get("summary", {})
                if s:
                    print(f"  J1 = {s.get('J1')}  J2 = {s.get('J2')}  ticks = {s.get('ticks')}")
            return 0
    except (OSError, ValueError) as exc:
        print(f"uav-replay: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - a foreign or damaged file: one clear line
        print(f"uav-replay: error: {args.log if args.cmd else args.recover[0]} is not a readable MCAP file "
              f"({type(exc).__name__}: {exc}); try uav-replay --recover", file=sys.stderr)
        return 2
    p.print_help()
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
