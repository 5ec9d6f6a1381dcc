"""`exoconsole archive info FILE` and `exoconsole archive repair FILE`."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("archive", help="describe or repair a session archive",
                       description="Describe a session archive, or write a complete copy of a killed one.")  # fmt: skip
    verbs = p.add_subparsers(dest="verb", metavar="VERB")
    info = verbs.add_parser("info", help="channels, message counts, duration, metadata; complete or salvaged")
    info.add_argument("file", type=Path)
    info.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    info.set_defaults(func=_info)
    rep = verbs.add_parser("repair", help="write a complete, indexed copy of a killed archive beside it")
    rep.add_argument("file", type=Path)
    rep.add_argument("--out", type=Path, help="path of the copy (default FILE_repaired.mcap beside it)")
    rep.add_argument("--force", action="store_true", help="write a copy even when the file is complete")
    rep.set_defaults(func=_repair)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def describe(path: Path) -> dict[str, Any]:
    """What `archive info` prints, as a dict (read without decoding the messages)."""
    from analysis.archive import read_raw

    raw = read_raw(path)
    counts: dict[int, int] = {}
    t_min, t_max = None, 0
    for seg in raw.segments:
        ids, n = np.unique(seg.channel_id, return_counts=True)
        for cid, k in zip(ids.tolist(), n.tolist()):
            counts[cid] = counts.get(cid, 0) + k
        if seg.log_time_ns.size:
            lo, hi = int(seg.log_time_ns.min()), int(seg.log_time_ns.max())
            t_min = lo if t_min is None else min(t_min, lo)
            t_max = max(t_max, hi)
    metadata: dict[str, dict[str, str]] = {}
    for name, data in raw.metadata_records:
        metadata.setdefault(name, {}).update(data)
    events = [json.loads(d) for _, d in raw.topic_messages("/events")]
    trial_status: dict[int, str] = {}
    for ev in events:
        if ev.get("type") == "trial_end":
            trial_status[int(ev.get("trial_index", -1))] = ev.get("detail", {}).get("status", "?")
    ends = [ev for ev in events if ev.get("type") == "session_end"]
    return {
        "file": str(path),
        "size_bytes": path.stat().st_size,
        "complete": raw.complete,
        "status": "complete" if raw.complete else "salvaged",
        "note": raw.note,
        "chunks": raw.chunks,
        "start_unix_ns": t_min or 0,
        "end_unix_ns": t_max,
        "duration_s": (t_max - t_min) / 1e9 if t_min is not None else 0.0,
        "channels": [
            {"topic": topic, "schema": schema_name, "message_encoding": "json", "messages": counts.get(cid, 0)}
            for cid, (topic, schema_name, _) in sorted(raw.channels.items())
        ],
        "metadata": metadata,
        "attachments": [{"name": n, "media_type": m, "bytes": len(d)} for n, m, d, _ in raw.attachment_records],
        "trials": {status: sum(1 for s in trial_status.values() if s == status) for status in sorted(set(trial_status.values()))},
        "session_status": ends[-1].get("detail", {}).get("status", "?") if ends else "not ended (killed?)",
    }


def _info(args: argparse.Namespace) -> int:
    from analysis.archive import ArchiveError

    try:
        d = describe(args.file)
    except ArchiveError as e:
        print(f"exoconsole archive info: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(d, indent=1))
        return 0
    start = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(d["start_unix_ns"] / 1e9)) if d["start_unix_ns"] else "-"
    print(f"file       {d['file']} ({d['size_bytes'] / 1e6:.2f} MB, {d['chunks']} chunks)")
    print(f"status     {d['status']}" + ("" if d["complete"] else f": {d['note']}"))
    print(f"session    {d['session_status']}; started {start}; {d['duration_s']:.1f} s of messages")
    if d["trials"]:
        print("trials     " + ", ".join(f"{n} {s}" for s, n in d["trials"].items()))
    print("channels")
    for c in d["channels"]:
        print(f"  {c['topic']:<12} {c['messages']:>9} messages  (json, schema {c['schema']})")
    print("metadata")
    for name, fields in d["metadata"].items():
        print(f"  {name}")
        for k, v in fields.items():
            print(f"    {k:<18} {v}")
    print("attachments")
    for a in d["attachments"]:
        print(f"  {a['name']:<22} {a['bytes']:>8} bytes  {a['media_type']}")
    return 0


def _repair(args: argparse.Namespace) -> int:
    from analysis.archive import ArchiveError, read_raw
    from console.archive import ArchiveWriteError, repair

    try:
        raw = read_raw(args.file)
    except ArchiveError as e:
        print(f"exoconsole archive repair: {e}", file=sys.stderr)
        return 2
    if raw.complete and not args.force:
        print(f"{args.file} is complete; nothing to repair (--force writes a copy anyway)")
        return 0
    if args.out is not None and args.out.exists():
        print(f"exoconsole archive repair: {args.out} exists; archives are never overwritten", file=sys.stderr)
        return 2
    try:
        out, raw = repair(args.file, args.out, raw)
    except ArchiveWriteError as e:
        print(f"exoconsole archive repair: {e}", file=sys.stderr)
        return 1
    n = len(raw.messages)
    print(out)
    print(f"repaired: {n} messages, {len(raw.metadata_records)} metadata records, "
          f"{len(raw.attachment_records)} attachments recovered ({raw.note})")  # fmt: skip
    return 0
