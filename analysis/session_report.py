"""Per-trial metrics of one session archive.

A session archive (`console/ARCHIVE.md`) is cut into trials by its `/events`:
each `trial_start` carries the trial (kind, condition, params,
`analysed_from_s`), each `trial_end` its status. Only a trial's analysed span
(from `analysed_from_s` after its start to its end) is measured. Signals are
resampled to 200 Hz and low-passed at 10 Hz (`analysis.signals`) before any
metric (`analysis.metrics`); references are resampled without filtering.

What is measured per kind (metric names carry their unit):
- step (bench): rise_time_s, settling_time_s, overshoot_pct (+ *_status strings), delay_s (onset to 10 %)
- ramp (bench): ramp_rmse_n
- force_sine (bench): gain_db, phase_deg, force_error_neg_pct, force_error_pos_pct, lag_s
- pendulum: angle_rmse_deg, force_rmse_n
- mjt (suit): angle_rmse_deg, force_rmse_n, sparc_angle, sparc_force (SPARC of each movement, out and
  back, on its own, then averaged; a movement's window is the reference's move widened by 0.25 s
  before and 0.5 s after)
- sine (suit): angle_rmse_deg, force_rmse_n, sparc_angle, sparc_force, gain_db / phase_deg (angle),
  angle_gain_db, angle_phase_deg, force_gain_db, force_phase_deg, force_error_neg_pct,
  force_error_pos_pct, lag_s
SPARC is taken of the speed profile |d/dt| of the filtered angle (deg/s) or force (N/s).
Force metrics on the suit compare the measured cable force with the G/A
reference from the measured angle (`force_ref_n` in the telemetry); in the
`unpowered` condition the cable is untethered, so there are none.
Per condition, across the frequencies of a sine sweep: angle_bandwidth_hz and
force_bandwidth_hz (see `condition_metrics`).

Friction identification (`friction-id`, `analysis.friction_id`), from the raw
telemetry (no filter: only means are taken). Friction force = motor_force_n
(the motor's force at the spool) - force_n (the load cell at the far end):
- friction_speed: friction_force_n and cable_speed_m_s, the means over the pull's
  constant-speed part (from analysed_from_s to pull_s; samples within +-100 % of
  the commanded speed, which drops stalls but keeps the encoder's quantisation
  at the slowest speeds), friction_samples
- friction_breakaway: breakaway_force_n, the friction force at the first sample the
  cable moves faster than 5 mm/s after having stood still
Per session (`friction_metrics`): viscous_slope_kg_s, viscous_intercept_n,
viscous_r_squared, viscous_n_pulls (+ viscous_status) over the pulls, and
breakaway_mean_n, breakaway_sd_n, breakaway_min_n, breakaway_max_n,
breakaway_ratio_max_min, breakaway_n over the break-away ramps.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis import friction_id
from analysis import metrics as m
from analysis import signals
from analysis.archive import Archive, ArchiveError, read_archive

RATE_HZ = signals.ANALYSIS_RATE_HZ
BASELINE_WINDOW_S = 0.25  # measured force this long before a step's onset is its baseline
LAG_SEARCH_S = 1.0  # cross-correlation lags searched within +-1 s ...


def lag_search_s(frequency_hz: float) -> float:
    """... and within half a period of a sine: a periodic signal's correlation peaks repeat every
    period, so only +-T/2 names its lag without ambiguity."""
    return min(LAG_SEARCH_S, 0.5 / frequency_hz) if frequency_hz > 0 else LAG_SEARCH_S
FRICTION_KINDS = ("friction_speed", "friction_breakaway")
ANALYSED_KINDS = ("step", "ramp", "force_sine", "pendulum", "mjt", "sine", *FRICTION_KINDS)
STEADY_SPEED_TOLERANCE = 1.0  # relative: the steady part keeps samples at 0..2x the commanded speed
BREAKAWAY_SPEED_M_S = 0.005  # the cable counts as moving above this speed
FRICTION_TRIAL_METRICS = ("cable_speed_m_s", "friction_force_n", "breakaway_force_n")
# The zero-phase filter spreads the fall at a step's end about this far back into the hold,
# so the hold's last samples are left out of the step metrics.
STEP_END_GUARD_S = 0.1


class NotASessionArchive(ArchiveError):
    """The file is MCAP but not an exoconsole session archive."""


@dataclass
class TrialResult:
    """One trial's metrics. `metrics` values are floats, None (with a `*_status` string saying why) or strings."""

    session: str
    index: int
    protocol: str
    condition: str | None
    kind: str
    status: str  # trial_end status: completed, skipped, aborted, faulted; "truncated" when the archive ends inside it
    params: dict[str, Any]
    metrics: dict[str, Any]
    # curves for figures (not in the JSON): e.g. a step's response around its onset
    trace: dict[str, np.ndarray] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "session": self.session, "index": self.index, "protocol": self.protocol, "condition": self.condition,
            "kind": self.kind, "metrics": _json_safe(self.metrics), "status": self.status, "params": _json_safe(self.params),
        }  # fmt: skip


@dataclass
class SessionResult:
    """Everything measured in one archive."""

    session: str  # session_id (shared by the parts of one session) or the file's stem
    path: Path
    protocol: str
    kind: str  # bench, pendulum, suit
    participant: str
    complete: bool
    note: str
    trials: list[TrialResult]
    condition_metrics: dict[str, dict[str, Any]]  # per condition, over a sine sweep: bandwidths
    rmse_by_target: dict[str, dict[str, float]]  # per condition: {"30": angle RMSE (deg), ...}
    problems: list[str] = field(default_factory=list)
    calibration: list[dict[str, Any]] = field(default_factory=list)  # each G/A fit of the session, as archived
    friction_metrics: dict[str, Any] = field(default_factory=dict)  # friction-id: viscous fit, break-away statistics

    def to_json(self) -> dict[str, Any]:
        return {
            "session": self.session, "path": str(self.path), "protocol": self.protocol, "kind": self.kind,
            "participant": self.participant, "complete": self.complete, "note": self.note,
            "n_trials": len(self.trials), "condition_metrics": _json_safe(self.condition_metrics),
            "angle_rmse_deg_by_target": _json_safe(self.rmse_by_target), "problems": list(self.problems),
            "calibration": _json_safe(self.calibration), "friction_metrics": _json_safe(self.friction_metrics),
        }  # fmt: skip


def _json_safe(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


# --- segmenting -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrialSpan:
    index: int
    detail: dict[str, Any]
    start_us: int
    end_us: int
    status: str


def trial_spans(archive: Archive) -> list[TrialSpan]:
    """One span per trial, from the `/events` trial_start / trial_end pairs, in time order.

    A trial interrupted by a pause or an e-stop runs again as attempt 2, 3, ...
    (`console/ARCHIVE.md`): the span is the attempt that completed, else the last
    one. Its status is the trial's last `trial_end` (a trial skipped while paused
    ends twice). The window is the attempt's own `[t_start_us, t_end_us)` from the
    trial_start detail when given (the setpoints' time base), cut at its trial_end.
    An attempt whose end is missing (the archive stops inside it) ends at the last
    telemetry sample, with status "truncated"."""
    open_: dict[int, tuple[int, dict[str, Any]]] = {}
    attempts: dict[int, list[TrialSpan]] = {}
    final_status: dict[int, str] = {}
    last_us = int(archive.telemetry["t_us"][-1]) if archive.telemetry["t_us"].size else 0
    for ev in archive.events:
        kind, idx = ev.get("type"), ev.get("trial_index")
        if not isinstance(idx, int):
            continue
        if kind == "trial_start":
            detail = dict(ev.get("detail") or {})
            open_[idx] = (int(detail.get("t_start_us", ev["t_us"])), detail)
        elif kind == "trial_end":
            status = str((ev.get("detail") or {}).get("status", "completed"))
            final_status[idx] = status
            if idx in open_:
                t0, detail = open_.pop(idx)
                end_us = int(ev["t_us"])
                if isinstance(detail.get("t_end_us"), int):
                    end_us = min(end_us, int(detail["t_end_us"]))
                attempts.setdefault(idx, []).append(TrialSpan(idx, detail, t0, max(t0, end_us), status))
    for idx, (t0, detail) in open_.items():
        attempts.setdefault(idx, []).append(TrialSpan(idx, detail, t0, max(t0, last_us), "truncated"))
        final_status[idx] = "truncated"
    spans = []
    for idx, tries in attempts.items():
        done = [a for a in tries if a.status == "completed"]
        chosen = done[-1] if done else tries[-1]
        spans.append(TrialSpan(idx, chosen.detail, chosen.start_us, chosen.end_us, final_status.get(idx, chosen.status)))
    return sorted(spans, key=lambda s: (s.start_us, s.index))


def _window(t_us: np.ndarray, start_us: int, end_us: int) -> slice:
    return slice(int(np.searchsorted(t_us, start_us, "left")), int(np.searchsorted(t_us, end_us, "right")))


# --- per kind -------------------------------------------------------------------------------------------------


@dataclass
class _TrialData:
    """A trial's analysed span on the 200 Hz grid; t_s from the trial's start."""

    t_s: np.ndarray
    angle_deg: np.ndarray
    force_n: np.ndarray
    force_ref_n: np.ndarray
    ref_angle_deg: np.ndarray | None
    ref_force_n: np.ndarray | None


def _f(params: Mapping[str, Any], key: str, default: float = float("nan")) -> float:
    try:
        return float(params.get(key, default))
    except (TypeError, ValueError):
        return default


def _step(data: _TrialData, params: Mapping[str, Any], pre_force_n: np.ndarray) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    amplitude_n = _f(params, "amplitude_n")
    pretension_n = _f(params, "pretension_n", 5.0)
    hold_s = _f(params, "hold_s", data.t_s[-1] - data.t_s[0])
    t, y = data.t_s, data.force_n
    onset_s, end_s = float(t[0]), float(t[0]) + hold_s
    if data.ref_force_n is not None and np.all(np.isfinite(data.ref_force_n)):
        high = data.ref_force_n >= 0.5 * (pretension_n + amplitude_n)
        if high.any():
            first = int(np.argmax(high))
            onset_s = float(t[first])
            after = np.flatnonzero(~high[first:])
            end_s = float(t[first + after[0]]) if after.size else float(t[-1])
    baseline = float(np.mean(pre_force_n)) if pre_force_n.size >= 5 else pretension_n
    keep = (t >= onset_s) & (t <= end_s - STEP_END_GUARD_S)
    if keep.sum() < 3 or amplitude_n == baseline:
        why = "no data in the step" if keep.sum() < 3 else "the step's target equals its baseline"
        return {"amplitude_n": amplitude_n, "rise_time_s": None, "rise_status": why, "delay_s": None,
                "settling_time_s": None, "settling_status": why, "overshoot_pct": None}, {}  # fmt: skip
    s = m.step_metrics(t[keep], y[keep], onset_s, amplitude_n, baseline=baseline)
    out = {
        "amplitude_n": amplitude_n, "rise_time_s": s.rise_time_s, "rise_status": s.rise_status, "delay_s": s.delay_s,
        "settling_time_s": s.settling_time_s, "settling_status": s.settling_status,
        "overshoot_pct": s.overshoot_pct, "baseline_n": s.baseline,
    }  # fmt: skip
    return out, {"t_s": t[keep] - onset_s, "force_n": y[keep]}


def _force_sine(data: _TrialData, params: Mapping[str, Any]) -> dict[str, Any]:
    f_hz = _f(params, "frequency_hz")
    ref = data.ref_force_n if data.ref_force_n is not None else data.force_ref_n
    out: dict[str, Any] = {"frequency_hz": f_hz}
    try:
        ratio, phase = m.gain_phase(data.t_s, ref, data.force_n, f_hz)
        out.update(gain_db=float(m.gain_db(ratio)), phase_deg=phase)
    except ValueError as e:
        out.update(gain_db=None, gain_status=str(e))
    neg, pos = m.normalised_force_error_pct(data.force_n, ref)
    out.update(force_error_neg_pct=neg, force_error_pos_pct=pos)
    if data.t_s.size >= 8:
        out["lag_s"] = m.cross_correlation_lag_s(ref, data.force_n, RATE_HZ, lag_search_s(f_hz))
    return out


def _speed_sparc(x: np.ndarray) -> float:
    """SPARC of the speed profile |dx/dt| of an already filtered signal."""
    return m.sparc(np.abs(signals.derivative(x, RATE_HZ)), RATE_HZ)


MOVE_PRE_S, MOVE_POST_S = 0.25, 0.5  # a movement's window: the reference's move, widened by these


def movement_windows(ref_angle_deg: np.ndarray, threshold: float = 0.01) -> list[slice]:
    """The reference's movements: runs where its speed exceeds `threshold` x its peak speed,
    widened by MOVE_PRE_S before and MOVE_POST_S after (the person's lag), in samples of the 200 Hz grid."""
    speed = np.abs(signals.derivative(ref_angle_deg, RATE_HZ))
    if speed.size == 0 or speed.max() <= 0:
        return []
    moving = np.concatenate([[False], speed > threshold * speed.max(), [False]])
    edges = np.flatnonzero(np.diff(moving.astype(np.int8)))
    pre, post = int(MOVE_PRE_S * RATE_HZ), int(MOVE_POST_S * RATE_HZ)
    return [slice(max(0, a - pre), min(speed.size, b + post)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _sparc_per_movement(x: np.ndarray, windows: list[slice]) -> float:
    """Mean SPARC over the movements (each out and each back move on its own), or of the whole span without them."""
    if not windows:
        return _speed_sparc(x)
    return float(np.mean([_speed_sparc(x[w]) for w in windows]))


def _tracking(data: _TrialData, with_force: bool, with_sparc: bool, per_movement: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if data.ref_angle_deg is not None:
        out["angle_rmse_deg"] = m.rmse(data.ref_angle_deg, data.angle_deg)
    windows = movement_windows(data.ref_angle_deg) if per_movement and data.ref_angle_deg is not None else []
    if with_sparc:
        out["sparc_angle"] = _sparc_per_movement(data.angle_deg, windows)
    if with_force:
        out["force_rmse_n"] = m.rmse(data.force_ref_n, data.force_n)
        if with_sparc:
            out["sparc_force"] = _sparc_per_movement(data.force_n, windows)
    return out


def _sine(data: _TrialData, params: Mapping[str, Any], with_force: bool) -> dict[str, Any]:
    f_hz = _f(params, "frequency_hz")
    out: dict[str, Any] = {"frequency_hz": f_hz}
    out.update(_tracking(data, with_force, with_sparc=True))
    try:
        if data.ref_angle_deg is not None:
            ratio, phase = m.gain_phase(data.t_s, data.ref_angle_deg, data.angle_deg, f_hz)
            out.update(angle_gain_db=float(m.gain_db(ratio)), angle_phase_deg=phase)
            out.update(gain_db=out["angle_gain_db"], phase_deg=phase)
        if with_force:
            ratio, phase = m.gain_phase(data.t_s, data.force_ref_n, data.force_n, f_hz)
            out.update(force_gain_db=float(m.gain_db(ratio)), force_phase_deg=phase)
    except ValueError as e:
        out["gain_status"] = str(e)
    if with_force:
        neg, pos = m.normalised_force_error_pct(data.force_n, data.force_ref_n)
        out.update(force_error_neg_pct=neg, force_error_pos_pct=pos)
        if data.t_s.size >= 8:
            out["lag_s"] = m.cross_correlation_lag_s(data.force_ref_n, data.force_n, RATE_HZ, lag_search_s(f_hz))
    return out


def trial_metrics(kind: str, condition: str | None, data: _TrialData, params: Mapping[str, Any],
                  pre_force_n: np.ndarray) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The metrics of one trial's analysed span (see the module docstring for what each kind gives)."""
    powered = condition != "unpowered"
    if kind == "step":
        return _step(data, params, pre_force_n)
    if kind == "ramp":
        ref = data.ref_force_n if data.ref_force_n is not None else data.force_ref_n
        return {"ramp_rmse_n": m.rmse(ref, data.force_n), "peak_n": _f(params, "peak_n")}, {}
    if kind == "force_sine":
        return _force_sine(data, params), {}
    if kind == "pendulum":
        return {"amplitude_deg": _f(params, "target_deg"), **_tracking(data, True, with_sparc=False)}, {}
    if kind == "mjt":
        return {"target_deg": _f(params, "target_deg"), **_tracking(data, powered, with_sparc=True, per_movement=True)}, {}
    if kind == "sine":
        return _sine(data, params, powered), {}
    return {}, {}


def friction_trial_metrics(kind: str, t_s: np.ndarray, cable_speed_m_s: np.ndarray, friction_force_n: np.ndarray,
                           params: Mapping[str, Any], analysed_from_s: float) -> dict[str, Any]:
    """A friction-id trial's metrics from its raw telemetry (t_s from the trial's start, speeds in m/s,
    friction force = motor force at the spool - load-cell force, N); see the module docstring."""
    if kind == "friction_speed":
        target = _f(params, "speed_m_s")
        steady = (t_s >= analysed_from_s) & (t_s < _f(params, "pull_s", float(t_s[-1]) if t_s.size else 0.0))
        v, f, n = friction_id.steady_pull_means(cable_speed_m_s[steady], friction_force_n[steady],
                                                target_speed_m_s=target, tolerance=STEADY_SPEED_TOLERANCE)  # fmt: skip
        out: dict[str, Any] = {"speed_m_s": target, "cable_speed_m_s": v, "friction_force_n": f, "friction_samples": n}
        if n == 0:
            out["friction_force_status"] = "no steady pull (the cable never moved at the commanded speed)"
        return out
    # break-away: the first motion after a standstill (the cable may still move when the trial starts)
    still = np.flatnonzero(cable_speed_m_s <= BREAKAWAY_SPEED_M_S)
    force = math.nan
    if still.size:
        i0 = int(still[0])
        force = friction_id.breakaway_force_n(friction_force_n[i0:], cable_speed_m_s[i0:], speed_threshold_m_s=BREAKAWAY_SPEED_M_S)
    out = {"breakaway_force_n": force, "peak_n": _f(params, "peak_n")}
    if not math.isfinite(force):
        out["breakaway_force_status"] = "the cable did not break away during the ramp"
    return out


def friction_session_metrics(trials: Sequence[TrialResult]) -> dict[str, Any]:
    """Per session: the viscous line F = k_v v + F_0 through the friction_speed trials' (speed, friction)
    means and the statistics of the friction_breakaway trials' break-away forces (N); {} without them."""
    out: dict[str, Any] = {}
    done = ("completed", "truncated")
    pulls = [t for t in trials if t.kind == "friction_speed" and t.status in done]
    if pulls:
        v = np.array([_nan_if_none(t.metrics.get("cable_speed_m_s")) for t in pulls])
        f = np.array([_nan_if_none(t.metrics.get("friction_force_n")) for t in pulls])
        fit = friction_id.fit_viscous_line(v, f)
        out.update(viscous_slope_kg_s=fit.slope_kg_s, viscous_intercept_n=fit.offset_n,
                   viscous_r_squared=fit.r_squared, viscous_rmse_n=fit.rmse_n, viscous_n_pulls=fit.n,
                   viscous_status=m.OK if fit.ok else "; ".join(fit.problems))  # fmt: skip
    ramps = [t for t in trials if t.kind == "friction_breakaway" and t.status in done]
    if ramps:
        b = friction_id.breakaway_statistics(np.array([_nan_if_none(t.metrics.get("breakaway_force_n")) for t in ramps]))
        out.update(breakaway_mean_n=b.mean_n, breakaway_sd_n=b.sd_n, breakaway_min_n=b.min_n, breakaway_max_n=b.max_n,
                   breakaway_ratio_max_min=b.ratio_max_min, breakaway_n=b.n, breakaway_n_without_motion=b.n_without_motion)  # fmt: skip
    return out


def _nan_if_none(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) else math.nan


# --- per session ----------------------------------------------------------------------------------------------


def condition_metrics(trials: Sequence[TrialResult], kind: str) -> dict[str, dict[str, Any]]:
    """Per condition, across the frequencies of its sine trials: bandwidths (Hz) with a status each.

    angle_bandwidth_hz: -3 dB below the low-frequency level of the angle gain (suit sine).
    force_bandwidth_hz: on the bench, -3 dB below the low-frequency force gain (force_sine);
    on the suit, the first frequency where the force gain leaves the +-3 dB band around its
    low-frequency level (`force_rise_3db_hz` is where it rises 3 dB above it,
    `force_drop_3db_hz` where it falls 3 dB below). None + "not reached within the
    tested range" when the tested frequencies never get there.
    """
    out: dict[str, dict[str, Any]] = {}
    by_cond: dict[str, list[TrialResult]] = {}
    for tr in trials:
        # a trial cut short by a fault or an abort is no point of the sweep
        if tr.kind in ("sine", "force_sine") and tr.condition is not None and tr.status in ("completed", "truncated"):
            by_cond.setdefault(tr.condition, []).append(tr)
    for cond, trs in by_cond.items():
        res: dict[str, Any] = {}
        f = [tr.metrics.get("frequency_hz") for tr in trs]

        def crossing(key: str, change_db: float) -> m.Crossing | None:
            pairs = [(fi, tr.metrics.get(key)) for fi, tr in zip(f, trs, strict=True)]
            pairs = [(fi, g) for fi, g in pairs if isinstance(g, float) and fi is not None]
            if len(pairs) < 2:
                return None
            return m.gain_crossing([p[0] for p in pairs], [p[1] for p in pairs], change_db)

        def put(name: str, c: m.Crossing | None) -> None:
            if c is not None:
                res[name], res[name.replace("_hz", "_status")] = c.frequency_hz, c.status

        if any(tr.kind == "force_sine" for tr in trs):
            put("force_bandwidth_hz", crossing("gain_db", -3.0))
        else:
            put("angle_bandwidth_hz", crossing("angle_gain_db", -3.0))
            rise, drop = crossing("force_gain_db", +3.0), crossing("force_gain_db", -3.0)
            put("force_rise_3db_hz", rise)
            put("force_drop_3db_hz", drop)
            if rise is not None and drop is not None:
                reached = [c.frequency_hz for c in (rise, drop) if c.frequency_hz is not None]
                first = min(reached) if reached else None
                res["force_bandwidth_hz"] = first
                res["force_bandwidth_status"] = m.OK if reached else m.NOT_REACHED_IN_RANGE
        if res:
            out[cond] = res
    return out


def _rmse_by_target(traces: list[tuple[str | None, float, np.ndarray, np.ndarray]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    by_cond: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = {}
    for cond, target, ref, meas in traces:
        by_cond.setdefault(str(cond), []).append((target, ref, meas))
    for cond, items in by_cond.items():
        g = m.rmse_by_group([i[1] for i in items], [i[2] for i in items], [f"{i[0]:g}" for i in items])
        out[cond] = dict(sorted(g.items(), key=lambda kv: float(kv[0])))
    return out


def analyse_archive(archive: Archive) -> SessionResult:
    """Per-trial metrics of a session archive (see the module docstring).

    Raises NotASessionArchive for an MCAP file that is not an exoconsole session."""
    protocol_meta = archive.metadata.get("protocol")
    if protocol_meta is None or "/telemetry" not in archive.message_counts and not archive.events:
        raise NotASessionArchive(
            f"{archive.path}: not an exoconsole session archive (it has no 'protocol' metadata and "
            f"no /telemetry or /events messages); analyze reads the .mcap files `exoconsole run` writes"
        )
    session_meta = archive.metadata.get("session", {})
    session_id = session_meta.get("session_id") or archive.path.stem
    protocol = protocol_meta.get("name", "?")
    kind = protocol_meta.get("kind", "?")
    participant = archive.metadata.get("participant", {}).get("id", "?")
    tel = archive.telemetry
    t_us = tel["t_us"]
    if t_us.size and np.any(np.diff(t_us) < 0):
        order = np.argsort(t_us, kind="stable")
        tel = {k: v[order] for k, v in tel.items()}
        t_us = tel["t_us"]
    ref = archive.reference
    problems: list[str] = []
    if not archive.complete:
        problems.append(f"{archive.path.name}: {archive.note}; analysed up to where it ends")
    trials: list[TrialResult] = []
    target_traces: list[tuple[str | None, float, np.ndarray, np.ndarray]] = []
    for span in trial_spans(archive):
        d = span.detail
        trial_kind = str(d.get("kind", "?"))
        if trial_kind == "rest":
            continue
        condition = d.get("condition")
        params = {k: v for k, v in d.items() if k not in _TRIAL_FIELDS}
        result = TrialResult(session_id, span.index, protocol, condition, trial_kind, span.status, params, {})
        trials.append(result)
        if trial_kind not in ANALYSED_KINDS or span.status == "skipped":
            continue
        from_us = span.start_us + int(round(float(d.get("analysed_from_s", 0.0) or 0.0) * 1e6))
        w = _window(t_us, from_us, span.end_us)
        mine = tel["trial_index"][w] == span.index  # the window's edges may hold between-trial samples
        if mine.sum() < 4:
            result.metrics["note"] = "no telemetry in the analysed span"
            continue
        tw = (t_us[w][mine] - span.start_us) / 1e6
        if trial_kind in FRICTION_KINDS:
            whole = _window(t_us, span.start_us, span.end_us)
            own = tel["trial_index"][whole] == span.index
            friction = tel["motor_force_n"][whole][own] - tel["force_n"][whole][own]
            if not np.any(np.isfinite(friction)):
                result.metrics["note"] = "no motor_force_n in this archive (written before wire protocol 1.1): no friction"
                continue
            result.metrics = friction_trial_metrics(trial_kind, (t_us[whole][own] - span.start_us) / 1e6,
                                                    tel["cable_speed_m_s"][whole][own], friction, params,
                                                    float(d.get("analysed_from_s", 0.0) or 0.0))  # fmt: skip
            continue
        _, cols = signals.condition(tw, {k: tel[k][w][mine] for k in ("angle_deg", "force_n", "force_ref_n")})
        grid_t, refs = _reference_on_grid(ref, span, from_us, tw)
        data = _TrialData(grid_t, cols["angle_deg"], cols["force_n"], cols["force_ref_n"],
                          refs.get("angle_deg"), refs.get("force_n"))
        pre = _window(t_us, span.start_us - int(BASELINE_WINDOW_S * 1e6), span.start_us - 1)
        try:
            result.metrics, result.trace = trial_metrics(trial_kind, condition, data, params, tel["force_n"][pre])
        except (ValueError, IndexError, ZeroDivisionError) as e:  # e.g. a span too short: say so, keep the rest
            result.metrics = {"note": f"not analysed: {e}"}
        if span.status == "truncated":
            result.metrics["note"] = "the archive ends inside this trial; analysed up to its end"
        if trial_kind in ("mjt", "pendulum") and data.ref_angle_deg is not None:
            target_traces.append((condition, _f(params, "target_deg"), data.ref_angle_deg, data.angle_deg))
    if not trials:
        problems.append(f"{archive.path.name}: no trials found in /events")
    elif not any(t.kind in ANALYSED_KINDS for t in trials):
        kinds = ", ".join(sorted({t.kind for t in trials}))
        problems.append(
            f"{archive.path.name}: a '{protocol}' session ({kind}) holds only {kinds} trials, which have no study "
            f"metrics; analyze measures {', '.join(ANALYSED_KINDS)} trials"
        )
    return SessionResult(
        session=session_id, path=archive.path, protocol=protocol, kind=kind, participant=participant,
        complete=archive.complete, note=archive.note, trials=trials,
        condition_metrics=condition_metrics(trials, kind), rmse_by_target=_rmse_by_target(target_traces),
        problems=problems, calibration=calibration_summaries(archive.events),
        friction_metrics=friction_session_metrics(trials),
    )  # fmt: skip


CALIBRATION_KEYS = ("model", "ok", "accepted", "decision", "rmse_n", "max_abs_residual_n", "mean_hysteresis_n",
                    "min_denominator", "cycles_found", "problems")  # fmt: skip


def calibration_summaries(events: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The G/A calibration fits the session archived (`calibration_fit` events), reduced to their checks:
    rmse_n, max_abs_residual_n (N), whether the fit was ok and accepted, and the problems found."""
    out = []
    for ev in events:
        if ev.get("type") == "calibration_fit":
            d = ev.get("detail") or {}
            out.append({"trial_index": ev.get("trial_index"), **{k: d[k] for k in CALIBRATION_KEYS if k in d}})
    return out


_TRIAL_FIELDS = ("index", "block", "condition", "kind", "controller", "reference", "start_s", "duration_s",
                 "analysed_from_s", "preview_s")  # fmt: skip


def _reference_on_grid(ref: Mapping[str, np.ndarray], span: TrialSpan, from_us: int,
                       tel_t_s: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The trial's /reference columns on the same 200 Hz grid as its telemetry (no filtering)."""
    grid_t = signals.uniform_time_s(tel_t_s)
    out: dict[str, np.ndarray] = {}
    r_t = ref.get("t_us")
    if r_t is None or r_t.size == 0:
        return grid_t, out
    lo, hi = int(np.searchsorted(r_t, from_us, "left")), int(np.searchsorted(r_t, span.end_us, "right"))
    sel = slice(lo, hi)
    mine = ref["trial_index"][sel] == span.index
    rt = (r_t[sel][mine] - span.start_us) / 1e6
    if rt.size < 2:
        return grid_t, out
    for name in ("angle_deg", "force_n"):
        v = ref[name][sel][mine]
        if np.isfinite(v).sum() >= 2:
            ok = np.isfinite(v)
            out[name] = np.interp(grid_t, rt[ok], v[ok])
    return grid_t, out


def analyse_file(path: Path | str) -> SessionResult:
    """`read_archive` then `analyse_archive`; raises ArchiveError (with a message) for unreadable files."""
    # only the columns analyse_archive uses are decoded while reading (the rest on first use)
    return analyse_archive(read_archive(path, columns=("t_us", "trial_index", "angle_deg", "force_n", "force_ref_n")))


def expanded_protocol(archive: Archive) -> dict[str, Any] | None:
    """The `expanded.json` attachment (the trial list as planned), if the archive has it."""
    raw = archive.attachments.get("expanded.json")
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return None
