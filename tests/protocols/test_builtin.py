"""Each built-in protocol expands with the study's numbers (DESIGN.md, protocols of the study)."""
from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from protocols import BUILTIN_DIR, Trial, list_protocols, load_protocol

NAMES = ["bench-step", "bench-ramp", "bench-sine", "pendulum", "friction-id", "ga-calibration",
         "familiarization", "mjt", "sine-sweep", "suit-study"]
BENCH_CONDITIONS = ("DF", "DFF", "IF")


def _of(expanded, kind: str, condition: str | None = "any") -> list[Trial]:
    return [t for t in expanded.trials if t.kind == kind and (condition == "any" or t.condition == condition)]


def test_the_ten_builtins_are_listed_and_nothing_else() -> None:
    entries = {e.name: e for e in list_protocols() if e.source == "built-in"}
    assert sorted(entries) == sorted(NAMES)
    assert sorted(p.stem for p in BUILTIN_DIR.glob("*.toml")) == sorted(NAMES)
    for e in entries.values():
        assert not e.problems and e.n_trials > 0 and e.total_duration_s > 0


@pytest.mark.parametrize("name", NAMES)
def test_builtin_trials_are_contiguous_and_round_trip_through_json(name: str) -> None:
    e = load_protocol(name).expand(participant_number=2)
    start = 0.0
    for i, t in enumerate(e.trials):
        assert t.index == i
        assert np.isclose(t.start_s, start)
        assert t.duration_s > 0 and 0 <= t.analysed_from_s < t.duration_s
        start += t.duration_s
        assert Trial.from_json(json.loads(json.dumps(t.to_json()))) == t
    assert np.isclose(e.total_duration_s, start)


@pytest.mark.parametrize("name", ["pendulum", "ga-calibration", "familiarization", "mjt", "sine-sweep", "suit-study"])
def test_angle_references_never_jump_between_trials(name: str) -> None:
    e = load_protocol(name).expand(participant_number=1)
    last = None
    for t in e.trials:
        if t.reference not in ("angle", "position"):
            last = None if t.kind == "rest" else last
            continue
        begin, end = t.reference_at(np.array([0.0, t.duration_s]))
        if last is not None:
            assert abs(begin - last) < 1e-6, (t.index, begin, last)
        last = end


def test_bench_step() -> None:
    e = load_protocol("bench-step").expand()
    assert e.condition_order == BENCH_CONDITIONS
    for c in BENCH_CONDITIONS:
        steps = _of(e, "step", c)
        assert len(steps) == 40
        assert Counter(t.params["amplitude_n"] for t in steps) == {15.0 * k: 4 for k in range(1, 11)}
        assert [t.params["amplitude_n"] for t in steps[:10]] == [15.0 * k for k in range(1, 11)]  # cycles in order
        assert {(t.params["hold_s"], t.params["rest_s"], t.params["pretension_n"], t.duration_s) for t in steps} == {(4, 4, 5, 8)}
        ref = steps[3].reference_at(np.array([0.0, 3.9, 4.1, 7.9]))
        assert ref.tolist() == [60.0, 60.0, 5.0, 5.0]


def test_bench_ramp() -> None:
    e = load_protocol("bench-ramp").expand()
    for c in BENCH_CONDITIONS:
        ramps = _of(e, "ramp", c)
        assert len(ramps) == 4
        t = ramps[0]
        assert t.params["rate_n_s"] == 50 and t.params["peak_n"] == 150
        lead = t.params["lead_s"]
        assert np.isclose(t.reference_at(np.array([lead + 3.0]))[0], 150.0)  # 0 to 150 N in 3 s
        assert t.reference == "force"


def test_bench_sine() -> None:
    e = load_protocol("bench-sine").expand()
    for c in BENCH_CONDITIONS:
        sines = _of(e, "force_sine", c)
        freqs = [t.params["frequency_hz"] for t in sines]
        assert freqs[0] == 0.05 and freqs[-1] == 2.5 and freqs == sorted(freqs)
        assert all(t.params["amplitude_n"] == 150 for t in sines)
        assert all(t.analysed_from_s == 5.0 for t in sines)
        assert 60 <= sines[0].duration_s <= 61 and 20 <= sines[-1].duration_s <= 21
        for t in sines:  # whole cycles: each ends at 0 N where the next starts
            assert np.isclose(t.duration_s * t.params["frequency_hz"], t.params["cycles"])
            assert np.isclose(t.reference_at(np.array([t.duration_s]))[0], 0.0, atol=1e-9)


def test_pendulum() -> None:
    e = load_protocol("pendulum").expand(seed=4)
    assert sorted(e.condition_order) == sorted(BENCH_CONDITIONS)
    for c in BENCH_CONDITIONS:
        trials = _of(e, "pendulum", c)
        assert Counter(t.params["target_deg"] for t in trials) == {30.0: 4, 60.0: 4, 90.0: 4}
        assert all(t.reference == "angle" for t in trials)


def test_friction_id() -> None:
    e = load_protocol("friction-id").expand()
    pulls = _of(e, "friction_speed")
    speeds = sorted(set(t.params["speed_m_s"] for t in pulls))
    assert len(speeds) == 27 and np.isclose(speeds[0], 0.0012) and np.isclose(speeds[-1], 0.22)
    assert np.allclose(np.diff(np.log(speeds)), np.log(0.22 / 0.0012) / 26)
    assert Counter(t.params["speed_m_s"] for t in pulls) == {v: 25 for v in speeds}
    assert {t.controller for t in pulls} == {"speed"} and {t.reference for t in pulls} == {"cable_speed"}
    breakaways = _of(e, "friction_breakaway")
    assert len(breakaways) == 44 and {t.controller for t in breakaways} == {"open_force"}
    assert e.total_duration_s < 45 * 60  # kept reasonable by the short pull distance


def test_ga_calibration() -> None:
    e = load_protocol("ga-calibration").expand()
    (t,) = e.trials
    assert t.kind == "calibration" and t.controller == "position" and t.reference == "position"
    lead = t.params.get("approach_s", 0.0)
    assert np.isclose(t.duration_s - lead, 30.0)
    assert np.isclose(t.analysed_from_s - lead, 10.0)  # first cycle not analysed
    ref = t.reference_at(lead + np.array([0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]))
    assert np.allclose(ref, [10, 90, 10, 90, 10, 90, 10])


def test_familiarization_is_calibration_then_mjt_practice() -> None:
    e = load_protocol("familiarization").expand(seed=3)
    assert e.trials[0].kind == "calibration"
    practice = e.trials[1:]
    assert practice and all(t.kind == "mjt" for t in practice)
    assert {t.params["target_deg"] for t in practice} == {30.0, 60.0, 90.0}


def test_mjt() -> None:
    orders = set()
    for seed in range(5):
        e = load_protocol("mjt").expand(seed=seed)
        assert len(e.trials) == 12 and all(t.kind == "mjt" for t in e.trials)
        assert Counter(t.params["target_deg"] for t in e.trials) == {30.0: 4, 60.0: 4, 90.0: 4}
        assert {t.params["peak_speed_deg_s"] for t in e.trials} == {84.0}
        assert {t.preview_s for t in e.trials} == {2.0}
        orders.add(tuple(t.params["target_deg"] for t in e.trials))
    assert len(orders) > 1  # shuffled


def test_sine_sweep() -> None:
    e = load_protocol("sine-sweep").expand()
    sines = _of(e, "sine")
    assert len(sines) == 20
    assert np.allclose([t.params["frequency_hz"] for t in sines], np.arange(1, 21) * 0.05)
    for t in sines:
        own = t.duration_s - t.params.get("approach_s", 0.0)
        assert 20 <= own < 60 + 1 / t.params["frequency_hz"]
        lead = t.params.get("approach_s", 0.0)
        assert t.reference_at(np.array([lead]))[0] == 50.0  # starts at 50 deg
        assert t.analysed_from_s - lead >= 1 / t.params["frequency_hz"] - 1e-9  # first cycle skipped
        assert (t.params["offset_deg"], t.params["amplitude_deg"]) == (50.0, 40.0)


def test_suit_study() -> None:
    e = load_protocol("suit-study").expand(participant_number=3)
    assert sorted(e.condition_order) == ["DF", "IF", "unpowered"]
    assert e.trials[0].kind == "calibration" and e.trials[0].condition is None
    rests = [t for t in e.trials if t.kind == "rest"]
    assert sum(1 for t in rests if t.duration_s == 300) == 2  # between the three conditions
    for c in e.condition_order:
        assert Counter(t.params["target_deg"] for t in e.trials if t.block == "mjt" and t.condition == c) == \
            {30.0: 4, 60.0: 4, 90.0: 4}
        assert len([t for t in e.trials if t.kind == "sine" and t.condition == c]) == 20
    firsts = [next(t for t in e.trials if t.block == "mjt" and t.condition == c) for c in e.condition_order]
    assert [f.index for f in firsts] == sorted(f.index for f in firsts)  # conditions run in the recorded order
    for rest in (t for t in rests if t.duration_s == 300):
        assert rest.condition == e.trials[rest.index + 1].condition  # a rest names the condition that follows
