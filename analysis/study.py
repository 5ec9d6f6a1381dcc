"""Across sessions: per-condition summaries and the study's tables.

Two kinds of summary:
- `summarise_trials`: every trial of the given sessions pooled per condition
  (what `exoconsole analyze` prints; n = trials, or sessions for the
  per-condition bandwidths).
- `study_tables`: mean +- SD per condition *across participants* (each
  participant's trials averaged first, n = participants) for the suit and
  pendulum, and across repetitions for the bench (one rig, no participants).

Every number is a mean of a metric from `analysis.metrics` via
`analysis.session_report`; a metric that does not exist for a trial (a step
that never reached 90 %, a bandwidth beyond the tested range) is not averaged
in: it is counted in `n_missing`.
"""
from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from analysis.archive import ArchiveError, warm_up
from analysis.session_report import SessionResult, TrialResult, analyse_file, condition_metrics, friction_session_metrics

# The metrics of `exoconsole analyze` (stable names, unit in the name).
METRIC_NAMES = (
    "angle_rmse_deg", "force_rmse_n", "sparc_angle", "sparc_force", "rise_time_s", "settling_time_s",
    "overshoot_pct", "ramp_rmse_n", "gain_db", "phase_deg", "force_bandwidth_hz", "angle_bandwidth_hz",
    "force_error_neg_pct", "force_error_pos_pct", "lag_s",
)  # fmt: skip
EXTRA_METRICS = ("angle_gain_db", "angle_phase_deg", "force_gain_db", "force_phase_deg", "delay_s")
SESSION_METRICS = ("force_bandwidth_hz", "angle_bandwidth_hz", "force_rise_3db_hz", "force_drop_3db_hz")
TRIAL_METRICS = tuple(n for n in METRIC_NAMES if n not in SESSION_METRICS) + EXTRA_METRICS


@dataclass(frozen=True)
class Stat:
    """mean and sample SD (ddof 1; None for n < 2) of the values that exist; n_missing counts those that did not."""

    mean: float | None
    sd: float | None
    n: int
    n_missing: int = 0

    def to_json(self) -> dict[str, Any]:
        return {"mean": self.mean, "sd": self.sd, "n": self.n, "n_missing": self.n_missing}


def stat(values: Iterable[Any]) -> Stat:
    """Stat of the finite numbers among `values`; None / NaN entries count as missing."""
    vals, missing = [], 0
    for v in values:
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            vals.append(float(v))
        else:
            missing += 1
    if not vals:
        return Stat(None, None, 0, missing)
    arr = np.asarray(vals)
    return Stat(float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else None, arr.size, missing)


# --- reading many sessions ------------------------------------------------------------------------------------


def _analyse_one(path: Path) -> SessionResult | str:
    try:
        return analyse_file(path)
    except ArchiveError as e:
        return str(e)
    except Exception as e:  # noqa: BLE001 - one bad file must not lose the others' results
        return f"{path}: analysis failed ({type(e).__name__}: {e}); the other files are analysed"


def analyse_files(paths: Sequence[Path], workers: int | None = None,
                  meanwhile: Callable[[], object] | None = None) -> tuple[list[SessionResult], list[str]]:  # fmt: skip
    """Analyse archives, in parallel processes when there are several; returns (results, error messages).

    `meanwhile` runs in this process while the workers analyse (e.g. importing what the report needs)."""
    paths = list(paths)
    workers = workers or min(len(paths), os.cpu_count() or 1)
    if workers > 1 and len(paths) > 1:
        warm_up()  # loaded once here, inherited by the forked workers instead of loaded in each
        with ProcessPoolExecutor(max_workers=workers) as pool:
            pending = pool.map(_analyse_one, paths)
            if meanwhile is not None:
                meanwhile()
            outs = list(pending)
    else:
        if meanwhile is not None:
            meanwhile()
        outs = [_analyse_one(p) for p in paths]
    return merge_parts([o for o in outs if isinstance(o, SessionResult)]), [o for o in outs if isinstance(o, str)]


def merge_parts(results: Sequence[SessionResult]) -> list[SessionResult]:
    """Join the parts of resumed sessions (same session_id) into one result, in part order.

    A trial index that appears in several parts keeps its last completed run. The
    per-condition bandwidths and the friction fit are recomputed over the joined trials; the per-target
    RMSE of the later part replaces the earlier one's for a condition both hold."""
    by_id: dict[str, list[SessionResult]] = {}
    for r in results:
        by_id.setdefault(r.session, []).append(r)
    out: list[SessionResult] = []
    for parts in by_id.values():
        if len(parts) == 1:
            out.append(parts[0])
            continue
        parts = sorted(parts, key=lambda r: r.path.name)
        trials: dict[int, TrialResult] = {}
        for r in parts:
            for t in r.trials:
                if t.index not in trials or t.status == "completed" or trials[t.index].status != "completed":
                    trials[t.index] = t
        joined = sorted(trials.values(), key=lambda t: t.index)
        first = parts[0]
        rmse: dict[str, dict[str, float]] = {}
        for r in parts:
            rmse.update(r.rmse_by_target)
        out.append(SessionResult(
            session=first.session, path=first.path, protocol=first.protocol, kind=first.kind,
            participant=first.participant, complete=all(r.complete for r in parts),
            note="; ".join(f"{r.path.name}: {r.note}" for r in parts), trials=joined,
            condition_metrics=condition_metrics(joined, first.kind), rmse_by_target=rmse,
            problems=[p for r in parts for p in r.problems], calibration=[c for r in parts for c in r.calibration],
            friction_metrics=friction_session_metrics(joined),
        ))  # fmt: skip
    return out


# Trials that ended early on a fault or an abort keep their metrics in the trial list but are not
# summarised: a cut-short trial is not a repetition of the task. A trial cut by the end of a salvaged
# archive is kept (it is what there is, and the archive says so).
SUMMARISED_STATUSES = ("completed", "truncated")


def _summarised(tr: TrialResult) -> bool:
    return tr.condition is not None and bool(tr.metrics) and tr.status in SUMMARISED_STATUSES


# --- pooled summary (analyze) ---------------------------------------------------------------------------------


def summarise_trials(results: Sequence[SessionResult]) -> dict[str, dict[str, Stat]]:
    """Per condition: every trial metric pooled over the trials of all sessions, and the
    per-condition bandwidths over sessions. Trials without a condition are left out."""
    values: dict[str, dict[str, list[Any]]] = {}
    for res in results:
        for tr in res.trials:
            if not _summarised(tr):
                continue
            for name in TRIAL_METRICS:
                if name in tr.metrics:
                    values.setdefault(tr.condition, {}).setdefault(name, []).append(tr.metrics[name])
        for cond, cm in res.condition_metrics.items():
            for name in SESSION_METRICS:
                if name in cm:
                    values.setdefault(cond, {}).setdefault(name, []).append(cm[name])
    return {c: {k: stat(v) for k, v in sorted(ms.items())} for c, ms in sorted(values.items())}


# --- the study's tables ---------------------------------------------------------------------------------------


def _level(v: Any) -> float | None:
    try:
        return round(float(v), 6)
    except (TypeError, ValueError):
        return None


def grouped(results: Sequence[SessionResult], kinds: Sequence[str], metric_names: Sequence[str],
            by: str | None = None, over: str = "participants") -> dict[tuple[str, float | None], dict[str, Stat]]:
    """Mean +- SD per (condition, level of `by`) of trial metrics of the given kinds.

    over="participants": each participant's trials (over all their sessions and parts)
    are averaged first, then mean +- SD across participants (n = participants). over="repetitions": all trials pooled
    (n = repetitions). A trial whose metric is None is counted missing.
    `by` names a trial parameter or a metric taken as a level, e.g. "amplitude_n",
    "target_deg", "frequency_hz"; None groups by condition only.
    """
    per: dict[tuple[str, float | None], dict[str, list[list[Any]]]] = {}
    # one list per participant: every session and part of a person counts once
    people = {p: i for i, p in enumerate(dict.fromkeys(r.participant or r.session for r in results))}
    for res in results:
        si = people[res.participant or res.session]
        for tr in res.trials:
            if tr.kind not in kinds or not _summarised(tr):
                continue
            level = None if by is None else _level(tr.metrics.get(by, tr.params.get(by)))
            cell = per.setdefault((tr.condition, level), {})
            for name in metric_names:
                lists = cell.setdefault(name, [[] for _ in people])
                lists[si].append(tr.metrics.get(name))
    out: dict[tuple[str, float | None], dict[str, Stat]] = {}
    for key in sorted(per, key=lambda k: (k[0], -1.0 if k[1] is None else k[1])):
        out[key] = {}
        for name, lists in per[key].items():
            if over == "repetitions":
                out[key][name] = stat(v for lst in lists for v in lst)
            else:
                # a participant none of whose trials has the metric counts as missing
                out[key][name] = stat(stat(lst).mean for lst in lists if lst)
    return out


def session_level(results: Sequence[SessionResult], names: Sequence[str] = SESSION_METRICS) -> dict[str, dict[str, Stat]]:
    """Per condition: mean +- SD across sessions of the per-session bandwidths (None = not reached, counted missing)."""
    vals: dict[str, dict[str, list[Any]]] = {}
    for res in results:
        for cond, cm in res.condition_metrics.items():
            for name in names:
                if name in cm:
                    vals.setdefault(cond, {}).setdefault(name, []).append(cm[name])
    return {c: {k: stat(v) for k, v in ms.items()} for c, ms in sorted(vals.items())}


def rmse_by_target(results: Sequence[SessionResult]) -> dict[tuple[str, float], Stat]:
    """Per (condition, target elevation): mean +- SD across participants of each one's pooled angle RMSE (deg)."""
    vals: dict[tuple[str, float], list[float]] = {}
    for res in results:
        for cond, by_target in res.rmse_by_target.items():
            for target, v in by_target.items():
                vals.setdefault((cond, float(target)), []).append(v)
    return {k: stat(v) for k, v in sorted(vals.items())}


@dataclass(frozen=True)
class StepBand:
    """Mean +- SD of step responses on a common time base (s from onset), force in N."""

    t_s: np.ndarray
    mean_n: np.ndarray
    sd_n: np.ndarray
    n: int


def step_bands(results: Sequence[SessionResult]) -> dict[str, dict[float, StepBand]]:
    """Per condition and amplitude (N): the mean +- SD (over repetitions) of the measured step responses."""
    traces: dict[str, dict[float, list[np.ndarray]]] = {}
    t_of: dict[str, dict[float, np.ndarray]] = {}
    for res in results:
        for tr in res.trials:
            if tr.kind != "step" or "force_n" not in tr.trace or not _summarised(tr):
                continue
            amp = _level(tr.params.get("amplitude_n"))
            if amp is None:
                continue
            traces.setdefault(tr.condition, {}).setdefault(amp, []).append(tr.trace["force_n"])
            t_of.setdefault(tr.condition, {})[amp] = tr.trace["t_s"]
    out: dict[str, dict[float, StepBand]] = {}
    for cond, by_amp in traces.items():
        for amp, ys in sorted(by_amp.items()):
            n = min(y.size for y in ys)
            stack = np.vstack([y[:n] for y in ys])
            sd = stack.std(axis=0, ddof=1) if len(ys) > 1 else np.zeros(n)
            out.setdefault(cond, {})[amp] = StepBand(t_of[cond][amp][:n], stack.mean(axis=0), sd, len(ys))
    return out


@dataclass
class Table:
    """One of the study's tables: a name (the CSV file's stem), a title, column names and rows."""

    name: str
    title: str
    columns: list[str]
    rows: list[list[Any]]

    def write_csv(self, directory: Path) -> Path:
        path = directory / f"{self.name}.csv"
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for row in self.rows:
                w.writerow(["" if v is None else (f"{v:.6g}" if isinstance(v, float) else v) for v in row])
        return path


def _stat_columns(names: Sequence[str]) -> list[str]:
    return [c for n in names for c in (f"{n}_mean", f"{n}_sd", f"{n}_n", f"{n}_missing")]


def _stat_values(stats: Mapping[str, Stat], names: Sequence[str]) -> list[Any]:
    out: list[Any] = []
    for n in names:
        s = stats.get(n, Stat(None, None, 0))
        out += [s.mean, s.sd, s.n, s.n_missing]
    return out


def _grouped_table(name: str, title: str, level: str | None, names: Sequence[str],
                   data: Mapping[tuple[str, float | None], Mapping[str, Stat]], over: str) -> Table:
    cols = ["condition"] + ([level] if level else []) + ["over"] + _stat_columns(names)
    rows = [[c] + ([lv] if level else []) + [over] + _stat_values(st, names) for (c, lv), st in data.items()]
    return Table(name, title, cols, rows)


STEP_METRICS = ("rise_time_s", "settling_time_s", "overshoot_pct", "delay_s")
SUIT_TRACKING = ("angle_rmse_deg", "force_rmse_n", "sparc_angle", "sparc_force")
SUIT_FREQUENCY = ("angle_gain_db", "angle_phase_deg", "force_gain_db", "force_phase_deg",
                  "force_error_neg_pct", "force_error_pos_pct", "lag_s", "angle_rmse_deg", "force_rmse_n")  # fmt: skip
BENCH_SINE = ("gain_db", "phase_deg", "force_error_neg_pct", "force_error_pos_pct", "lag_s")


@dataclass
class StudyResults:
    """Everything the report shows; each table is also written as CSV."""

    sessions: list[SessionResult]
    errors: list[str]
    tables: list[Table]
    step: dict[tuple[str, float | None], dict[str, Stat]]
    bench_sine: dict[tuple[str, float | None], dict[str, Stat]]
    suit_tracking: dict[tuple[str, float | None], dict[str, Stat]]
    suit_frequency: dict[tuple[str, float | None], dict[str, Stat]]
    bandwidth: dict[str, dict[str, Stat]]
    step_bands: dict[str, dict[float, StepBand]]


def study_tables(results: Sequence[SessionResult], errors: Sequence[str] = ()) -> StudyResults:
    """The study's tables from analysed sessions (see the module docstring for how each is averaged)."""
    bench = [r for r in results if r.kind == "bench"]
    people = [r for r in results if r.kind != "bench"]
    step = grouped(bench, ("step",), STEP_METRICS, "amplitude_n", over="repetitions")
    ramp = grouped(bench, ("ramp",), ("ramp_rmse_n",), over="repetitions")
    bench_sine = grouped(bench, ("force_sine",), BENCH_SINE, "frequency_hz", over="repetitions")
    pendulum = grouped(people, ("pendulum",), ("angle_rmse_deg", "force_rmse_n"), "amplitude_deg")
    suit_tracking = grouped(people, ("mjt", "sine"), SUIT_TRACKING)
    suit_mjt = grouped(people, ("mjt",), SUIT_TRACKING)
    suit_sine = grouped(people, ("sine",), SUIT_TRACKING)
    suit_frequency = grouped(people, ("sine",), SUIT_FREQUENCY, "frequency_hz")
    bandwidth = session_level(results)
    by_target = rmse_by_target(people)
    tables = [
        _grouped_table("bench_step", "Bench step responses per controller and amplitude", "amplitude_n", STEP_METRICS, step, "repetitions"),
        _grouped_table("bench_ramp", "Bench ramp force RMSE per controller", None, ("ramp_rmse_n",), ramp, "repetitions"),
        _grouped_table("bench_sine", "Bench force sine per controller and frequency", "frequency_hz", BENCH_SINE, bench_sine, "repetitions"),
        _grouped_table("pendulum", "Pendulum angle and force RMSE per controller and amplitude", "amplitude_deg",
                       ("angle_rmse_deg", "force_rmse_n"), pendulum, "participants"),
        _grouped_table("suit_tracking", "Suit: RMSE and SPARC per condition (minimum-jerk and sine tasks)", None,
                       SUIT_TRACKING, suit_tracking, "participants"),
        _grouped_table("suit_mjt", "Suit, minimum-jerk task: RMSE and SPARC per condition", None, SUIT_TRACKING, suit_mjt, "participants"),
        _grouped_table("suit_sine", "Suit, sine task: RMSE and SPARC per condition", None, SUIT_TRACKING, suit_sine, "participants"),
        Table("suit_rmse_by_target", "Suit, minimum-jerk task: angle RMSE per target elevation",
              ["condition", "target_deg", "over"] + _stat_columns(["angle_rmse_deg"]),
              [[c, t, "participants", s.mean, s.sd, s.n, s.n_missing] for (c, t), s in by_target.items()]),
        Table("bandwidth", "Bandwidth per condition (sine sweeps), across sessions",
              ["condition", "over"] + _stat_columns(SESSION_METRICS),
              [[c, "sessions"] + _stat_values(st, SESSION_METRICS) for c, st in bandwidth.items()]),
        _grouped_table("suit_frequency", "Suit, sine task: gains, phases, force errors and lag per frequency", "frequency_hz",
                       SUIT_FREQUENCY, suit_frequency, "participants"),
    ]  # fmt: skip
    tables = [t for t in tables if t.rows]
    return StudyResults(list(results), list(errors), tables, step, bench_sine, suit_tracking, suit_frequency,
                        bandwidth, step_bands(bench))


def trial_rows(results: Sequence[SessionResult]) -> Table:
    """Every trial's metrics, one row each (the raw numbers behind every table)."""
    names = sorted({k for r in results for t in r.trials for k in t.metrics})
    rows = [[r.participant, r.session, r.protocol, t.index, t.condition, t.kind, t.status] + [t.metrics.get(k) for k in names]
            for r in results for t in r.trials]  # fmt: skip
    return Table("trials", "Every trial", ["participant", "session", "protocol", "index", "condition", "kind", "status", *names], rows)


def write_tables(study: StudyResults, directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    return [t.write_csv(directory) for t in (*study.tables, trial_rows(study.sessions))]


def by_condition(data: Mapping[tuple[str, float | None], Mapping[str, Stat]]) -> dict[str, dict[float | None, Mapping[str, Stat]]]:
    """Reshape {(condition, level): stats} to {condition: {level: stats}} (for the figures)."""
    out: dict[str, dict[float | None, Mapping[str, Stat]]] = {}
    for (c, lv), st in data.items():
        out.setdefault(c, {})[lv] = st
    return out


def sessions_in(directory: Path) -> list[Path]:
    """Every session archive (*.mcap) under `directory`, sorted."""
    return sorted(p for p in directory.rglob("*.mcap") if p.is_file())

