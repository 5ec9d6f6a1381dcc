"""Per-trial metrics from real MCAP files whose plants have closed-form answers."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from analysis import metrics as m
from analysis.archive import ArchiveError
from analysis.session_report import NotASessionArchive, analyse_file, friction_trial_metrics

from synthetic_sessions import SUIT_ANGLE_TAU_S, SUIT_FORCE_DELAY_S, SUIT_FREQS_HZ


def test_bench_step_rise_time_per_amplitude_and_controller(bench_step_archive: Path) -> None:
    res = analyse_file(bench_step_archive)
    assert res.protocol == "bench-step" and res.complete and not res.problems
    steps = [t for t in res.trials if t.kind == "step"]
    assert len(steps) == 7
    for tr in steps[:6]:
        tau = 0.08 if tr.condition == "DF" else 0.2
        assert tr.metrics["rise_status"] == m.OK
        # the 10 Hz zero-phase filter smooths the corner at the onset a little
        assert tr.metrics["rise_time_s"] == pytest.approx(tau * np.log(9), rel=0.05)
        assert tr.metrics["settling_time_s"] == pytest.approx(tau * np.log(20), rel=0.05)
        assert tr.metrics["overshoot_pct"] < 1.0
        assert tr.metrics["baseline_n"] == pytest.approx(5.0, abs=0.01)
        assert tr.trace["t_s"][0] == pytest.approx(0.0, abs=1e-9)
    short = steps[6]
    assert short.metrics["rise_time_s"] is None and short.metrics["rise_status"] == m.DID_NOT_REACH_90
    assert short.metrics["settling_status"] == m.DID_NOT_SETTLE


def test_suit_session_every_metric(suit_archive: Path) -> None:
    res = analyse_file(suit_archive)
    sines = {(t.condition, t.metrics["frequency_hz"]): t.metrics for t in res.trials if t.kind == "sine"}
    assert len(sines) == 2 * len(SUIT_FREQS_HZ)
    for (cond, f), mt in sines.items():
        h = 1 / (1 + 2j * np.pi * f * SUIT_ANGLE_TAU_S[cond])
        assert mt["angle_gain_db"] == pytest.approx(20 * np.log10(abs(h)), abs=0.05)
        assert mt["angle_phase_deg"] == pytest.approx(np.degrees(np.angle(h)), abs=0.5)
        assert mt["lag_s"] == pytest.approx(SUIT_FORCE_DELAY_S[cond], abs=0.004)
        assert mt["force_phase_deg"] == pytest.approx(-360 * f * SUIT_FORCE_DELAY_S[cond], abs=1.5)
        # measured force lags its reference, so the error is both signs, summing to the mean error
        assert mt["force_error_neg_pct"] < 0 < mt["force_error_pos_pct"]
        for k in ("angle_rmse_deg", "force_rmse_n", "sparc_angle", "sparc_force"):
            assert np.isfinite(mt[k])
    for cond, tau in SUIT_ANGLE_TAU_S.items():
        cm = res.condition_metrics[cond]
        expected = np.sqrt(10**0.3 - 1) / (2 * np.pi * tau)
        if expected < max(SUIT_FREQS_HZ):
            assert cm["angle_bandwidth_hz"] == pytest.approx(expected, rel=0.1)
        else:
            assert cm["angle_bandwidth_hz"] is None and cm["angle_bandwidth_status"] == m.NOT_REACHED_IN_RANGE
        assert "force_bandwidth_hz" in cm
    mjts = [t for t in res.trials if t.kind == "mjt"]
    assert len(mjts) == 6
    for t in mjts:
        err = 2.0 if t.condition == "DF" else 1.0
        # the synthetic angle error is err sin(pi t) over the whole trial
        tt = np.arange(int((1.875 * t.params["target_deg"] / 84.0 + 3.0) * 200)) / 200
        assert t.metrics["angle_rmse_deg"] == pytest.approx(np.sqrt(np.mean((err * np.sin(np.pi * tt)) ** 2)), rel=0.01)
        assert t.metrics["force_rmse_n"] == pytest.approx(2.0, abs=0.05)
        assert -3.0 < t.metrics["sparc_angle"] < 0
    assert set(res.rmse_by_target["DF"]) == {"30", "60", "90"}


def test_truncated_archive_is_analysed_up_to_its_end(suit_archive: Path, tmp_path: Path) -> None:
    data = suit_archive.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    res = analyse_file(cut)
    full = analyse_file(suit_archive)
    assert not res.complete
    assert res.problems and "analysed up to where it ends" in res.problems[0]
    assert 0 < len(res.trials) < len(full.trials)
    last = res.trials[-1]
    assert last.status == "truncated" or all(t.status == "completed" for t in res.trials)
    # the trials it has are the same as in the full file
    first = res.trials[0]
    assert first.metrics["angle_rmse_deg"] == pytest.approx(full.trials[0].metrics["angle_rmse_deg"])


def test_other_mcap_is_refused_with_a_message(tmp_path: Path) -> None:
    p = tmp_path / "other.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="x", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/camera", message_encoding="json", schema_id=sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    with pytest.raises(NotASessionArchive, match="not an exoconsole session archive"):
        analyse_file(p)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world")
    with pytest.raises(ArchiveError, match="not an MCAP"):
        analyse_file(junk)


def test_sparc_of_an_out_and_back_move_is_taken_per_movement() -> None:
    from analysis.session_report import RATE_HZ, _sparc_per_movement, movement_windows

    t = np.arange(0, 6, 1 / RATE_HZ)
    up = np.clip((t - 1.0) / 1.2, 0, 1)
    down = np.clip((t - 3.5) / 1.2, 0, 1)
    mj = lambda x: 10 * x**3 - 15 * x**4 + 6 * x**5  # noqa: E731
    ref = 60 * (mj(up) - mj(down))
    windows = movement_windows(ref)
    assert len(windows) == 2
    assert _sparc_per_movement(ref, windows) == pytest.approx(-1.4058, abs=0.02)
    # the whole span (two movements) is rougher, which is why moves are measured one by one
    assert _sparc_per_movement(ref, []) < -2.0


def test_a_session_of_another_kind_says_what_is_measured(tmp_path: Path) -> None:
    from synthetic_sessions import SyntheticSession, SyntheticTrial, write_session

    def sig(t: np.ndarray) -> dict[str, np.ndarray]:
        return {"angle_deg": np.zeros_like(t), "force_n": np.full_like(t, 20.0), "force_ref_n": np.zeros_like(t)}

    trials = [SyntheticTrial("calibration", None, 2.0, {"amplitude_deg": 90.0}, sig, reference="position")]
    p = write_session(tmp_path / "C_ga-calibration.mcap", SyntheticSession("ga-calibration", "suit", "C", trials))
    res = analyse_file(p)
    assert res.trials[0].metrics == {} and res.friction_metrics == {}
    assert "holds only calibration trials" in res.problems[0] and "analyze measures step" in res.problems[0]


def test_friction_speed_trial_averages_the_steady_pull_only() -> None:
    t = np.arange(0, 3.0, 0.005)
    pull_s, target = 2.0, 0.02
    v = np.where(t < pull_s, target * np.minimum(1.0, t / 0.1), -0.05)  # ramp up, pull, pay out
    friction = np.where(t < pull_s, 3.0 + 40.0 * v + np.where(t < 0.15, 20.0, 0.0), -5.0)  # a start transient
    out = friction_trial_metrics("friction_speed", t, v, friction, {"speed_m_s": target, "pull_s": pull_s}, 0.15)
    assert out["cable_speed_m_s"] == pytest.approx(target)
    assert out["friction_force_n"] == pytest.approx(3.0 + 40.0 * target)
    assert out["friction_samples"] == int(np.sum((t >= 0.15) & (t < pull_s)))


def test_breakaway_is_the_first_motion_after_a_standstill() -> None:
    t = np.arange(0, 3.0, 0.005)
    friction = 5.0 + 10.0 * t
    v = np.where(t < 0.2, 0.03, np.where(t < 1.5, 0.0, 0.02))  # still moving at the start, then stuck, then slips
    out = friction_trial_metrics("friction_breakaway", t, v, friction, {"peak_n": 40.0}, 0.0)
    assert out["breakaway_force_n"] == pytest.approx(5.0 + 10.0 * t[np.argmax(t >= 1.5)])
    never = friction_trial_metrics("friction_breakaway", t, np.zeros_like(t), friction, {"peak_n": 40.0}, 0.0)
    assert np.isnan(never["breakaway_force_n"]) and "did not break away" in never["breakaway_force_status"]


def test_calibration_fits_are_reported_with_their_checks(tmp_path: Path) -> None:
    from synthetic_sessions import SyntheticSession, mjt_trial, write_session

    fit = {"model": "ga_fitted_six_parameter", "ok": True, "accepted": True, "rmse_n": 2.5, "max_abs_residual_n": 6.0,
           "params": {"a1": 1.0}, "bins": {"angle_deg": [1, 2]}}  # fmt: skip
    s = SyntheticSession("suit-study", "suit", "P", [mjt_trial("DF", 30.0, 1.0)], extra_events=[("calibration_fit", fit)])
    res = analyse_file(write_session(tmp_path / "c.mcap", s))
    assert res.calibration == [{"trial_index": -1, "model": "ga_fitted_six_parameter", "ok": True, "accepted": True,
                                "rmse_n": 2.5, "max_abs_residual_n": 6.0}]  # fmt: skip


def test_an_interrupted_trial_is_measured_on_the_attempt_that_completed(tmp_path: Path) -> None:
    """Attempt 1 is aborted by a pause half-way (samples keep the trial's index), attempt 2 completes."""
    from synthetic_sessions import SyntheticSession, mjt_trial, write_session

    from analysis.archive import read_archive
    from analysis.session_report import analyse_archive, trial_spans

    good = mjt_trial("DF", 60.0, 1.0)
    bad = mjt_trial("DF", 60.0, 10.0)
    bad.status = "aborted"
    arc = read_archive(write_session(tmp_path / "a.mcap", SyntheticSession("mjt", "suit", "P", [bad, good])))
    # make the two archived trials two attempts of one trial index 0
    for ev in arc.events:
        if ev.get("trial_index") == 1:
            ev["trial_index"] = 0
    arc.telemetry["trial_index"][arc.telemetry["trial_index"] == 1] = 0
    arc.reference["trial_index"][arc.reference["trial_index"] == 1] = 0
    spans = trial_spans(arc)
    assert len(spans) == 1 and spans[0].status == "completed"
    res = analyse_archive(arc)
    assert len(res.trials) == 1
    assert res.trials[0].metrics["angle_rmse_deg"] < 1.0  # the 1-deg attempt, not the 10-deg one


def test_sine_lag_is_searched_within_half_a_period() -> None:
    from analysis import metrics
    from analysis.session_report import RATE_HZ, lag_search_s

    t = np.arange(0, 20, 1 / RATE_HZ)
    f = 2.0  # period 0.5 s: the correlation also peaks at 0.1 - 0.5 and 0.1 + 0.5 s
    ref, meas = np.sin(2 * np.pi * f * t), np.sin(2 * np.pi * f * (t - 0.1))
    assert lag_search_s(f) == 0.25 and lag_search_s(0.1) == 1.0
    assert metrics.cross_correlation_lag_s(ref, meas, RATE_HZ, lag_search_s(f)) == pytest.approx(0.1, abs=1e-3)
