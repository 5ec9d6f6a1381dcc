"""Seeded expansion, condition orders and the Latin square."""
from __future__ import annotations

import itertools
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import ProtocolError, load_protocol, parse_protocol
from protocols.randomisation import balanced_latin_square, condition_order, shuffled, stream

THREE = ("unpowered", "DF", "IF")


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_same_seed_same_trials_and_the_seed_is_recorded(seed: int) -> None:
    p = load_protocol("suit-study")
    a, b = p.expand(seed=seed), p.expand(seed=seed)
    assert a.seed == seed and a.to_json()["seed"] == seed
    assert a.to_json() == b.to_json()


def test_participant_number_is_the_default_seed_and_explicit_seed_wins() -> None:
    p = load_protocol("mjt")
    assert p.expand(participant_number=7).seed == 7
    assert p.expand(participant_number=7, seed=99).seed == 99
    assert p.expand(participant_number=7).to_json()["participant_number"] == 7


def test_without_participant_or_seed_a_fresh_seed_is_drawn_and_recorded() -> None:
    p = load_protocol("mjt")
    e = p.expand()
    again = p.expand(seed=e.seed)
    assert e.trials == again.trials


def test_different_seeds_give_different_shuffles() -> None:
    p = load_protocol("mjt")
    orders = {tuple(t.params["target_deg"] for t in p.expand(seed=s).trials) for s in range(20)}
    assert len(orders) >= 15


@pytest.mark.parametrize("n", range(1, 8))
def test_balanced_latin_square_properties(n: int) -> None:
    rows = balanced_latin_square(n)
    assert len(rows) == (2 * n if n % 2 == 1 and n > 1 else n)
    for row in rows:
        assert sorted(row) == list(range(n))
    # every condition equally often in every position
    positions = Counter((i, c) for row in rows for i, c in enumerate(row))
    assert len(set(positions.values())) == 1 and len(positions) == n * n
    # first-order carry-over balanced: every ordered pair adjacent equally often
    if n > 1:
        pairs = Counter((a, b) for row in rows for a, b in zip(row, row[1:]))
        assert len(pairs) == n * (n - 1) and len(set(pairs.values())) == 1


def test_suit_study_is_balanced_over_two_latin_square_cycles() -> None:
    p = load_protocol("suit-study")
    k = len(p.conditions)
    orders = [p.expand(participant_number=n).condition_order for n in range(1, 2 * k + 1)]
    counts = Counter((i, c) for o in orders for i, c in enumerate(o))
    assert sorted(set(c for o in orders for c in o)) == sorted(THREE)
    assert set(counts.values()) == {2}
    assert len(set(orders)) == 6  # with three conditions the balanced design is every order once
    assert p.expand(participant_number=1).condition_order == p.expand(participant_number=7).condition_order


def test_latin_square_of_four_conditions_cycles_every_four_participants() -> None:
    conds = ("unpowered", "DF", "DFF", "IF")
    orders = [condition_order(conds, "latin_square", 0, n) for n in range(1, 9)]
    assert orders[:4] == orders[4:]
    counts = Counter((i, c) for o in orders for i, c in enumerate(o))
    assert set(counts.values()) == {2}


def test_fixed_and_random_orders() -> None:
    assert condition_order(THREE, "fixed", 5, 3) == THREE
    randoms = {condition_order(THREE, "random", s, None) for s in range(30)}
    assert len(randoms) > 3 and all(sorted(o) == sorted(THREE) for o in randoms)
    assert condition_order(THREE, "random", 11, None) == condition_order(THREE, "random", 11, None)


def test_shuffle_is_a_permutation_and_reproducible() -> None:
    items = list(range(12))
    a = shuffled(items, stream(3, "x"))
    assert sorted(a) == items and a == shuffled(items, stream(3, "x")) and a != items


def test_condition_override_restricts_the_session() -> None:
    p = load_protocol("suit-study")
    e = p.expand(participant_number=1, conditions=["DF"])
    assert e.condition_order == ("DF",)
    assert {t.condition for t in e.trials if t.block in ("mjt", "sine-sweep")} == {"DF"}
    assert not any(t.kind == "rest" and t.duration_s == 300 for t in e.trials)
    e = load_protocol("mjt").expand(seed=1, conditions=["DFF"])
    assert {t.condition for t in e.trials} == {"DFF"}


@pytest.mark.parametrize("name,conditions,needle", [
    ("suit-study", ["XX"], "unknown condition (got 'XX'"),
    ("bench-step", ["unpowered"], "unknown condition (got 'unpowered'"),
    ("ga-calibration", ["DF"], "no per-condition blocks"),
    ("mjt", ["DF", "DF"], "empty or repeated"),
])
def test_bad_condition_override_is_refused(name: str, conditions: list[str], needle: str) -> None:
    with pytest.raises(ProtocolError) as err:
        load_protocol(name).expand(seed=0, conditions=conditions)
    assert any(needle in line and line.startswith(f"{name}: conditions:") for line in err.value.problems)


def test_bad_participant_number_is_refused() -> None:
    with pytest.raises(ProtocolError) as err:
        load_protocol("mjt").expand(participant_number=0)
    assert "participant_number: out of range (got 0" in str(err.value)


MINI = """
description = "two blocks"
kind = "suit"
end_effector = "suit"
[conditions]
names = ["DF", "IF"]
order = "latin_square"
rest_between_s = 10
[[blocks]]
name = "once"
trial = "calibration"
scope = "once"
controller = "position"
[[blocks]]
name = "task"
trial = "mjt"
shuffle = true
repetitions = 2
rest_after_s = 5
[blocks.reference]
target_deg = [30, 90]
peak_speed_deg_s = 84
"""


def test_blocks_groups_rests_and_approaches() -> None:
    e = parse_protocol(MINI, "mini").expand(participant_number=2)
    kinds = [(t.block, t.condition) for t in e.trials]
    assert kinds[0] == ("once", None)
    c1, c2 = e.condition_order
    assert kinds[1:] == [("task", c1)] * 4 + [("rest", c2)] * 2 + [("task", c2)] * 4  # last rest dropped
    assert [t.duration_s for t in e.trials if t.kind == "rest"] == [5.0, 10.0]
    calib = e.trials[0]
    assert calib.params["approach_from_deg"] == 0.0 and calib.analysed_from_s == calib.params["approach_s"]
    first_task = e.trials[1]
    assert first_task.params["approach_from_deg"] == 10.0  # the sweep ended at 10 deg; the task starts at 0
    assert "approach_s" not in e.trials[2].params


def test_trial_at_finds_the_running_trial() -> None:
    e = load_protocol("mjt").expand(seed=1)
    t = e.trials[5]
    assert e.trial_at(t.start_s + 0.01) == t
    assert e.trial_at(-1) is None and e.trial_at(e.total_duration_s + 1) is None


def test_every_combination_of_inputs_is_deterministic() -> None:
    p = load_protocol("pendulum")
    for participant, seed in itertools.product([None, 1, 4], [None, 0, 8]):
        if participant is None and seed is None:
            continue
        assert p.expand(participant, seed).to_json() == p.expand(participant, seed).to_json()


def test_session_reference_reaches_into_the_next_trial() -> None:
    import numpy as np

    e = load_protocol("mjt").expand(seed=2)
    a, b = e.trials[0], e.trials[1]
    t = np.array([-0.5, a.start_s + 1.0, b.start_s + 0.5, e.total_duration_s + 0.1])
    ref = e.reference_at(t)
    assert np.isnan(ref[0]) and np.isnan(ref[-1])
    assert ref[1] == a.reference_at(np.array([1.0]))[0]
    assert ref[2] == b.reference_at(np.array([0.5]))[0]
    assert len({a, b, a}) == 2  # trials hash
