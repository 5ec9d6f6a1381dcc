"""The study report: one self-contained HTML file (inline SVG figures, tables) beside the CSV tables."""
from __future__ import annotations

import html
import io
import os
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from analysis import figures
from analysis.session_report import SessionResult
from analysis.study import StudyResults, Table, by_condition, study_tables, write_tables

# (caption, (figure function, *its arguments))
FigureSpec = tuple[str, tuple[Any, ...]]


def figure_svg(fig: Figure) -> str:
    """The figure as an inline <svg> element (text kept as text, so it stays searchable and sharp)."""
    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})  # constrained layout: no second "tight" pass
    svg = buf.getvalue()
    return svg[svg.index("<svg"):]


def _table_html(t: Table) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in t.columns)

    def cell(v: object) -> str:
        if v is None:
            return "<td class=na>-</td>"
        if isinstance(v, float):
            return f"<td>{v:.4g}</td>"
        return f"<td>{html.escape(str(v))}</td>"

    rows = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in t.rows)
    return (f"<h3>{html.escape(t.title)}</h3><p class=file>{html.escape(t.name)}.csv</p>"
            f"<div class=scroll><table><tr>{head}</tr>{rows}</table></div>")  # fmt: skip


def figure_specs(study: StudyResults) -> list[FigureSpec]:
    """What the report draws, as (caption, (figure function, *its arguments)): plain data, so that
    the figures can be drawn in worker processes."""
    out: list[FigureSpec] = []
    suit_f = by_condition(study.suit_frequency)
    powered = {c: v for c, v in suit_f.items() if c != "unpowered"}
    bw = {c: {k: s.mean for k, s in st.items()} for c, st in study.bandwidth.items()}
    angle_bw = {c: v.get("angle_bandwidth_hz") for c, v in bw.items()}
    force_bw = {c: v.get("force_bandwidth_hz") for c, v in bw.items()}
    if suit_f:
        out.append(("Suit, sine task: arm elevation angle against its reference, mean +- SD across participants; "
                    "dashed: bandwidth", (figures.bode_figure, suit_f, "angle_gain_db", "angle_phase_deg", "Angle", angle_bw)))
        out.append(("Suit, sine task: cable force against the G/A reference from the measured angle; dashed: force bandwidth",
                    (figures.bode_figure, powered, "force_gain_db", "force_phase_deg", "Force", force_bw)))
        out.append(("Suit, sine task: normalised mean force error (circles negative, squares positive part) and lag of the "
                    "cross-correlation maximum, against frequency",
                    (figures.frequency_figure, powered, [(("force_error_neg_pct", "force_error_pos_pct"), "force error (%)"),
                                                         (("lag_s",), "lag (s)")], "Force error and lag")))
    tracking = {c: st for (c, _), st in study.suit_tracking.items()}
    if tracking:
        panels = [("angle_rmse_deg", "angle RMSE (deg)"), ("force_rmse_n", "force RMSE (N)"),
                  ("sparc_angle", "SPARC angle"), ("sparc_force", "SPARC force")]
        out.append(("Suit: RMSE and SPARC per condition (minimum-jerk and sine tasks), mean +- SD across participants",
                    (figures.condition_bars_figure, tracking, panels, "Tracking and smoothness")))
    bench_f = by_condition(study.bench_sine)
    if bench_f:
        out.append(("Bench, force sine: measured against commanded force per controller, mean +- SD over repetitions",
                    (figures.bode_figure, bench_f, "gain_db", "phase_deg", "Bench force", force_bw)))
    if study.step_bands:
        out.append(("Bench steps: measured force from the step onset, mean +- SD over repetitions per amplitude "
                    "(dotted: target)", (figures.step_response_figure, study.step_bands)))
    return out  # fmt: skip


def _build(spec: FigureSpec) -> Figure:
    fn, *args = spec[1]
    return fn(*args)


def _render_svg(spec: FigureSpec) -> str:
    return figure_svg(_build(spec))


def study_figures(study: StudyResults) -> list[tuple[str, Figure]]:
    """The report's figures, (caption, Figure), for what the sessions hold."""
    return [(spec[0], _build(spec)) for spec in figure_specs(study)]


def render_figures(study: StudyResults, workers: int | None = None) -> list[tuple[str, str]]:
    """(caption, inline SVG) of each figure, drawn in parallel processes when there are cores to spare."""
    specs = figure_specs(study)
    workers = workers or min(len(specs), os.cpu_count() or 1)
    if workers > 1 and len(specs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            svgs = list(pool.map(_render_svg, specs))
    else:
        svgs = [_render_svg(spec) for spec in specs]
    return [(spec[0], svg) for spec, svg in zip(specs, svgs, strict=True)]


def session_figures(result: SessionResult) -> list[tuple[str, Figure]]:
    """The same figures for one session (the operator dashboard's view of the session at hand)."""
    return study_figures(study_tables([result]))


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222;line-height:1.4}
h1{font-size:1.5em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;font-size:12px} td,th{border:1px solid #ddd;padding:2px 6px;text-align:right}
th{background:#f3f3f3;position:sticky;top:0} td.na{color:#999} .scroll{overflow-x:auto;max-height:480px}
figure{margin:1.5em 0} figcaption{font-size:13px;color:#444} .file{font-size:11px;color:#777;margin:0}
.warn{color:#a40}
"""


def write_report(study: StudyResults, out_dir: Path, title: str = "exoconsole study report", workers: int | None = None) -> Path:
    """Write the CSV tables and `report.html` (self-contained) into out_dir; returns the HTML path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_tables(study, out_dir)
    parts = [f"<!doctype html><html><head><meta charset=utf-8><title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             f"<p>{len(study.sessions)} sessions, generated {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC. "
             "Signals at 200 Hz, low-passed at 10 Hz (2nd-order Butterworth, zero phase). Suit and pendulum: mean +- SD "
             "across participants (each participant's trials averaged first); bench: across repetitions. Values that do "
             "not exist (a step that never reached 90 %, a bandwidth above the tested range) are counted as missing, "
             "never averaged in.</p>"]  # fmt: skip
    rows = "".join(
        f"<tr><td>{html.escape(r.participant)}</td><td>{html.escape(r.protocol)}</td><td>{html.escape(r.path.name)}</td>"
        f"<td>{len(r.trials)}</td><td>{'yes' if r.complete else html.escape(r.note)}</td></tr>"
        for r in study.sessions
    )
    parts.append(f"<h2>Sessions</h2><table><tr><th>participant</th><th>protocol</th><th>file</th><th>trials</th>"
                 f"<th>complete</th></tr>{rows}</table>")  # fmt: skip
    problems = [p for r in study.sessions for p in r.problems] + list(study.errors)
    if problems:
        parts.append("<ul>" + "".join(f"<li class=warn>{html.escape(p)}</li>" for p in problems) + "</ul>")
    parts.append("<h2>Figures</h2>")
    for caption, svg in render_figures(study, workers):
        parts.append(f"<figure>{svg}<figcaption>{html.escape(caption)}</figcaption></figure>")
    parts.append("<h2>Tables</h2>")
    parts += [_table_html(t) for t in study.tables]
    parts.append("</body></html>")
    path = out_dir / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
