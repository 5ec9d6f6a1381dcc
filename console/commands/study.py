"""`exoconsole study DIR [--out REPORT_DIR]`: every session archive in a folder -> the study's tables and report.

Writes one CSV per table and a self-contained `report.html` into REPORT_DIR
(default DIR/report), and prints where they are.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path



def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="the study's tables (CSV) and report (HTML) from a folder of sessions",
                       description="Analyse every session archive (*.mcap) under DIR: mean +- SD per condition across "
                                   "participants, the study's tables as CSV and an HTML report with figures.")  # fmt: skip
    p.add_argument("dir", type=Path, metavar="DIR", help="folder holding session archives (searched recursively)")
    p.add_argument("--out", type=Path, metavar="REPORT_DIR", help="where to write the report (default DIR/report)")
    p.add_argument("--workers", type=int, default=None, help="processes to analyse sessions in (default: one per core)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    # scipy and matplotlib load only when the command runs, not with every `exoconsole`;
    # matplotlib (for the report) loads while the worker processes analyse the sessions
    from analysis.study import analyse_files, sessions_in, study_tables

    if not args.dir.is_dir():
        print(f"exoconsole study: {args.dir} is not a folder (give the folder holding the session .mcap files)", file=sys.stderr)
        return 2
    paths = [p for p in sessions_in(args.dir) if args.out is None or args.out.resolve() not in p.resolve().parents]
    if not paths:
        print(f"exoconsole study: no session archives (*.mcap) under {args.dir}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"exoconsole study: --workers {args.workers}: accepted 1 or more", file=sys.stderr)
        return 2
    results, errors = analyse_files(paths, args.workers, meanwhile=lambda: importlib.import_module("analysis.report"))
    for e in errors:
        print(f"exoconsole study: skipped: {e}", file=sys.stderr)
    for r in results:
        for p in r.problems:
            print(f"exoconsole study: warning: {p}", file=sys.stderr)
    if not results:
        print("exoconsole study: none of the files could be analysed", file=sys.stderr)
        return 2
    out = args.out or (args.dir / "report")
    from analysis.report import write_report

    try:
        html_path = write_report(study_tables(results, errors), out, workers=args.workers)
    except OSError as e:
        print(f"exoconsole study: cannot write the report to {out}: {e.strerror or e}", file=sys.stderr)
        return 1
    print(f"{len(results)} sessions analysed; report: {html_path}; tables: {out}/*.csv")
    return 0
