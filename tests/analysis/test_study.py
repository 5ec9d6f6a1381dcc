"""Aggregation: mean +- SD across participants (each one's trials first) or across repetitions; missing stays missing."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from analysis.session_report import SessionResult, TrialResult
from analysis.study import grouped, session_level, stat, summarise_trials


def _session(name: str, values: list[float | None], kind: str = "suit") -> SessionResult:
    trials = [TrialResult(name, i, "p", "DF", "mjt", "completed", {"target_deg": 30.0}, {"angle_rmse_deg": v, "target_deg": 30.0})
              for i, v in enumerate(values)]  # fmt: skip
    return SessionResult(name, Path(name), "p", kind, name, True, "complete", trials,
                         {"DF": {"angle_bandwidth_hz": None if name == "B" else 0.5}}, {})  # fmt: skip


def test_stat_counts_missing_and_uses_the_sample_sd() -> None:
    s = stat([1.0, 2.0, None, float("nan"), 3.0])
    assert (s.mean, s.n, s.n_missing) == (2.0, 3, 2)
    assert s.sd == pytest.approx(1.0)
    assert stat([4.0]).sd is None and stat([]).mean is None


def test_across_participants_averages_each_participant_first() -> None:
    a, b = _session("A", [1.0, 1.0, 1.0, 1.0]), _session("B", [3.0])
    out = grouped([a, b], ("mjt",), ("angle_rmse_deg",))[("DF", None)]["angle_rmse_deg"]
    assert out.mean == pytest.approx(2.0) and out.n == 2  # not (4 * 1 + 3) / 5
    assert out.sd == pytest.approx(np.std([1.0, 3.0], ddof=1))
    reps = grouped([a, b], ("mjt",), ("angle_rmse_deg",), over="repetitions")[("DF", None)]["angle_rmse_deg"]
    assert reps.mean == pytest.approx(7 / 5) and reps.n == 5
    by_target = grouped([a, b], ("mjt",), ("angle_rmse_deg",), "target_deg")
    assert list(by_target) == [("DF", 30.0)]


def test_a_participant_without_the_metric_is_missing_not_zero() -> None:
    out = grouped([_session("A", [2.0]), _session("B", [None, None])], ("mjt",), ("angle_rmse_deg",))
    s = out[("DF", None)]["angle_rmse_deg"]
    assert (s.mean, s.n, s.n_missing) == (2.0, 1, 1)


def test_pooled_summary_and_session_level_bandwidths() -> None:
    sessions = [_session("A", [1.0, None]), _session("B", [3.0])]
    summary = summarise_trials(sessions)
    assert summary["DF"]["angle_rmse_deg"].n == 2 and summary["DF"]["angle_rmse_deg"].n_missing == 1
    bw = session_level(sessions)["DF"]["angle_bandwidth_hz"]
    assert (bw.mean, bw.n, bw.n_missing) == (0.5, 1, 1)


def test_parts_of_a_resumed_session_are_joined_and_count_once() -> None:
    from analysis.study import merge_parts

    p1 = _session("A", [1.0, 1.0])
    p2 = _session("A", [9.0, 3.0, 3.0])
    p2.path = Path("A_part2")
    p2.trials = p2.trials[1:]  # the second part runs trials 1 and 2 again / on
    merged = merge_parts([p1, p2])
    assert len(merged) == 1 and [t.index for t in merged[0].trials] == [0, 1, 2]
    assert [t.metrics["angle_rmse_deg"] for t in merged[0].trials] == [1.0, 3.0, 3.0]
    out = grouped(merged + [_session("B", [5.0])], ("mjt",), ("angle_rmse_deg",))[("DF", None)]["angle_rmse_deg"]
    assert out.n == 2 and out.mean == pytest.approx((7 / 3 + 5) / 2)


def test_bandwidth_ignores_sine_trials_cut_short() -> None:
    from analysis.session_report import condition_metrics

    def sine(i: int, f: float, g: float, status: str = "completed") -> TrialResult:
        return TrialResult("A", i, "p", "DF", "sine", status, {"frequency_hz": f},
                           {"frequency_hz": f, "angle_gain_db": g, "force_gain_db": g})  # fmt: skip

    trials = [sine(0, 0.1, 0.0), sine(1, 0.2, -1.0), sine(2, 0.4, -2.0), sine(3, 0.5, -9.0, "faulted")]
    cm = condition_metrics(trials, "suit")["DF"]
    assert cm["angle_bandwidth_hz"] is None and cm["angle_bandwidth_status"] == "not reached within the tested range"
    trials[3].status = "completed"
    assert condition_metrics(trials, "suit")["DF"]["angle_bandwidth_hz"] == pytest.approx(
        np.exp(np.log(0.4) + (1 / 7) * (np.log(0.5) - np.log(0.4))))
