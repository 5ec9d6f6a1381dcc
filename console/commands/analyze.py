"""`exoconsole analyze FILE... [--json]`: per-trial metrics and per-condition summaries of session archives.

The JSON (stable; see README "analysis"):
    {"sessions": [{"session", "path", "protocol", "kind", "participant", "complete", "note", "n_trials",
                   "condition_metrics", "angle_rmse_deg_by_target", "problems", "calibration",
                   "friction_metrics"}],
     "trials": [{"session", "index", "protocol", "condition", "kind", "metrics": {...}, "status", "params"}],
     "summary": {CONDITION: {METRIC: {"mean", "sd", "n", "n_missing"}}}}
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # scipy and the metrics load only when the command runs, not with every `exoconsole`
    from analysis.session_report import SessionResult
    from analysis.study import Stat


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="per-trial metrics and per-condition summaries of session archives",
                       description="Analyse session archives (.mcap): the study's metrics per trial and per condition.")  # fmt: skip
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help="session archive(s) written by `exoconsole run`")
    p.add_argument("--json", action="store_true", help="print the results as JSON (documented in the README)")
    p.set_defaults(func=_run)


def as_json(results: list["SessionResult"], summary: dict[str, dict[str, "Stat"]]) -> dict[str, Any]:
    return {
        "sessions": [r.to_json() for r in results],
        "trials": [t.to_json() for r in results for t in r.trials],
        "summary": {c: {k: s.to_json() for k, s in ms.items()} for c, ms in summary.items()},
    }


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _print_text(results: list["SessionResult"], summary: dict[str, dict[str, "Stat"]]) -> None:
    from analysis.session_report import FRICTION_TRIAL_METRICS
    from analysis.study import METRIC_NAMES

    shown_names = set(METRIC_NAMES) | set(FRICTION_TRIAL_METRICS)

    for r in results:
        print(f"{r.path.name}: {r.protocol} ({r.kind}), participant {r.participant}, {len(r.trials)} trials"
              + ("" if r.complete else f" [{r.note}]"))
        for t in r.trials:
            shown = {k: v for k, v in t.metrics.items() if k in shown_names or k.endswith("_status") and v != "ok"}
            level = next((f"{k}={_fmt(t.params[k])}" for k in ("amplitude_n", "frequency_hz", "target_deg") if k in t.params), "")
            body = ", ".join(f"{k} {_fmt(v)}" for k, v in shown.items()) or "(no metrics for this kind)"
            status = "" if t.status == "completed" else f" [{t.status}]"
            print(f"  #{t.index:<3} {t.kind:<10} {str(t.condition):<10} {level:<18} {body}{status}")
        for c in r.calibration:
            print(f"  G/A calibration fit: rmse {_fmt(c.get('rmse_n'))} N, max residual {_fmt(c.get('max_abs_residual_n'))} N, "
                  f"{'accepted' if c.get('accepted') else 'not accepted'}" + (f" ({c['decision']})" if c.get("decision") else ""))
        for cond, cm in r.condition_metrics.items():
            print(f"  {cond}: " + ", ".join(f"{k} {_fmt(v)}" for k, v in cm.items()))
        if r.friction_metrics:
            print("  friction: " + ", ".join(f"{k} {_fmt(v)}" for k, v in r.friction_metrics.items()))
    if summary:
        print("summary (mean +- sd, n):")
        for cond, ms in summary.items():
            print(f"  {cond}")
            for k, s in ms.items():
                miss = f", {s.n_missing} missing" if s.n_missing else ""
                print(f"    {k:<22} {_fmt(s.mean)} +- {_fmt(s.sd)} (n {s.n}{miss})")


def _run(args: argparse.Namespace) -> int:
    from analysis.study import analyse_files, summarise_trials

    folders = [str(f) for f in args.files if f.is_dir()]
    if folders:
        print(f"exoconsole analyze: {', '.join(folders)} is a folder; give .mcap files (or use `exoconsole study DIR`)",
              file=sys.stderr)  # fmt: skip
        return 2
    missing = [str(f) for f in args.files if not f.is_file()]
    if missing:
        print(f"exoconsole analyze: no such file: {', '.join(missing)} (give .mcap archives written by `exoconsole run`)",
              file=sys.stderr)  # fmt: skip
        return 2
    results, errors = analyse_files(args.files)
    for e in errors:
        print(f"exoconsole analyze: {e}", file=sys.stderr)
    for r in results:
        for p in r.problems:
            print(f"exoconsole analyze: warning: {p}", file=sys.stderr)
    if not results:
        return 2
    summary = summarise_trials(results)
    if args.json:
        json.dump(as_json(results, summary), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        _print_text(results, summary)
    return 2 if errors else 0
