"""`exoconsole export FILE --format csv|mat --out DIR`: tables for spreadsheets, pandas and MATLAB."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export an archive to CSV (one table per channel) or MATLAB .mat",
                       description="Export a session archive: CSV per channel (telemetry.csv, reference.csv, "
                                   "events.csv, config.csv, metadata.json) or one .mat file; units are in the column names.")  # fmt: skip
    p.add_argument("file", type=Path, help="the session archive (.mcap); a killed one is salvaged")
    p.add_argument("--format", choices=("csv", "mat"), default="csv", help="csv (default) or mat")
    p.add_argument("--out", type=Path, required=True, help="folder for the exported files")
    p.add_argument("--force", action="store_true", help="overwrite files of an earlier export in --out")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from analysis.archive import ArchiveError, read_archive
    from console.export import ExportError, export_csv, export_mat

    try:
        arc = read_archive(args.file)
    except ArchiveError as e:
        print(f"exoconsole export: {e}", file=sys.stderr)
        return 2
    try:
        written = (export_csv if args.format == "csv" else export_mat)(arc, args.out, overwrite=args.force)
    except ExportError as e:
        print(f"exoconsole export: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"exoconsole export: writing to {args.out} failed: {e.strerror or e}", file=sys.stderr)
        return 1
    for p in written:
        print(p)
    if not arc.complete:
        print(f"exoconsole export: note: {arc.note}", file=sys.stderr)
    return 0
