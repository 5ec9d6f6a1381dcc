"""Validation: every class of bad input gets `FILE: key.path: problem (got X; accepted Y)`."""
from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import ProtocolError, load_protocol, parse_protocol
from protocols.schema import protocol_from_dict

GOOD = """\
description = "a small valid protocol"
kind = "suit"
end_effector = "suit"
preview_s = 2.0
assistance = 0.75

[conditions]
names = ["DF", "IF"]
order = "random"

[[blocks]]
name = "mjt"
trial = "mjt"
repetitions = 2
shuffle = true

[blocks.reference]
target_deg = [30, 60]
peak_speed_deg_s = 84
"""

LINE = re.compile(r"^(?P<file>[^:]+): (?P<path>[^:]+): (?P<problem>.+) \(got (?P<got>.+); accepted (?P<accepted>.+)\)$")


def problems_of(tmp_path: Path, text: str) -> list[str]:
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ProtocolError) as err:
        load_protocol(str(path))
    assert str(path) in err.value.problems[0]
    return err.value.problems


def one_problem(tmp_path: Path, text: str) -> re.Match:
    problems = problems_of(tmp_path, text)
    assert len(problems) == 1, problems
    m = LINE.match(problems[0])
    assert m, problems[0]
    return m


def test_good_file_loads(tmp_path: Path) -> None:
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    p = load_protocol(str(path))
    assert p.name == "good" and p.conditions == ("DF", "IF") and p.source_text == GOOD and p.source_path == path
    assert len(p.expand(seed=1).trials) == 8


def test_unknown_key_suggests_the_close_one_and_is_not_also_missing(tmp_path: Path) -> None:
    m = one_problem(tmp_path, GOOD.replace("description =", "descripton ="))
    assert m["path"] == "descripton" and "did you mean 'description'?" in m["problem"]
    m = one_problem(tmp_path, GOOD.replace("peak_speed_deg_s", "peak_speed_deg"))
    assert m["path"] == "blocks[0].reference.peak_speed_deg" and "'peak_speed_deg_s'" in m["problem"]


def test_unknown_key_without_a_close_match_lists_the_accepted_keys(tmp_path: Path) -> None:
    m = one_problem(tmp_path, GOOD + "\n[extras]\nfoo = 1\n")
    assert m["path"] == "extras" and "did you mean" not in m["problem"] and "blocks" in m["accepted"]


def test_wrong_type(tmp_path: Path) -> None:
    m = one_problem(tmp_path, GOOD.replace("preview_s = 2.0", 'preview_s = "2 s"'))
    assert m["path"] == "preview_s" and "wrong type" in m["problem"] and m["got"] == "'2 s'"
    m = one_problem(tmp_path, GOOD.replace("shuffle = true", "shuffle = 1"))
    assert m["path"] == "blocks[0].shuffle" and m["accepted"] == "true or false"
    m = one_problem(tmp_path, GOOD.replace("repetitions = 2", "repetitions = 2.5"))
    assert m["path"] == "blocks[0].repetitions" and "whole number" in m["problem"]


def test_missing_field(tmp_path: Path) -> None:
    problems = problems_of(tmp_path, GOOD.replace("peak_speed_deg_s = 84\n", ""))
    assert problems == [f"{tmp_path / 'p.toml'}: blocks[0].reference.peak_speed_deg_s: missing "
                        f"(accepted a speed > 0 and <= 1000 deg/s (peak elevation speed of each move))"]
    problems = problems_of(tmp_path, GOOD.replace('kind = "suit"\n', ""))
    assert len(problems) == 1 and ": kind: missing (accepted one of bench, pendulum, suit)" in problems[0]


@pytest.mark.parametrize("old,new,path,got", [
    ("peak_speed_deg_s = 84", "peak_speed_deg_s = 0", "blocks[0].reference.peak_speed_deg_s", "0"),
    ("target_deg = [30, 60]", "target_deg = [30, 200]", "blocks[0].reference.target_deg[1]", "200"),
    ("target_deg = [30, 60]", "target_deg = [-5, 60]", "blocks[0].reference.target_deg[0]", "-5"),
    ("assistance = 0.75", "assistance = 1.5", "assistance", "1.5"),
    ("preview_s = 2.0", "preview_s = -1.0", "preview_s", "-1.0"),
    ("peak_speed_deg_s = 84", "peak_speed_deg_s = 8400", "blocks[0].reference.peak_speed_deg_s", "8400"),
])
def test_out_of_range_values(tmp_path: Path, old: str, new: str, path: str, got: str) -> None:
    m = one_problem(tmp_path, GOOD.replace(old, new))
    assert m["path"] == path and m["problem"] == "out of range" and m["got"] == got


BENCH = """\
description = "bench"
kind = "bench"
end_effector = "fixed"
[conditions]
names = ["DF"]
[[blocks]]
name = "steps"
trial = "step"
[blocks.reference]
amplitude_n = 250
[[blocks]]
name = "sine"
trial = "force_sine"
[blocks.reference]
frequency_hz = 0
duration_s = -3
"""


def test_forces_above_the_rig_limit_and_non_positive_frequencies_and_durations_all_at_once(tmp_path: Path) -> None:
    problems = problems_of(tmp_path, BENCH)
    found = {LINE.match(p)["path"]: LINE.match(p) for p in problems}
    assert set(found) == {"blocks[0].reference.amplitude_n", "blocks[1].reference.frequency_hz",
                          "blocks[1].reference.duration_s"}
    assert "220 N" in found["blocks[0].reference.amplitude_n"]["accepted"]
    assert found["blocks[1].reference.frequency_hz"]["accepted"] == "a frequency > 0 and <= 10 Hz"


def test_unknown_choice_suggests(tmp_path: Path) -> None:
    m = one_problem(tmp_path, GOOD.replace('order = "random"', 'order = "latin-square"'))
    assert m["path"] == "conditions.order" and "did you mean 'latin_square'?" in m["problem"]
    m = one_problem(tmp_path, GOOD.replace('names = ["DF", "IF"]', 'names = ["DF", "IFF"]'))
    assert m["path"] == "conditions.names[1]" and "unpowered, DF, DFF, IF" in m["accepted"]


def test_cross_field_and_structure_problems(tmp_path: Path) -> None:
    m = one_problem(tmp_path, GOOD.replace("target_deg = [30, 60]", "target_deg = [30, 60]\nhold_s = [1, 2, 3]"))
    assert m["path"] == "blocks[0].reference" and "different lengths" in m["problem"]
    m = one_problem(tmp_path, GOOD.replace("shuffle = true", "shuffle = true\nskip_cycles = 1"))
    assert m["path"] == "blocks[0].skip_cycles" and "no cycles" in m["problem"]
    m = one_problem(tmp_path, GOOD.replace('end_effector = "suit"', 'end_effector = "fixed"'))
    assert m["path"] == "end_effector" and "does not fit" in m["problem"]
    m = one_problem(tmp_path, GOOD.replace("shuffle = true", "shuffle = true\nskip_s = 100"))
    assert m["path"] == "blocks[0].skip_s" and "skips the whole trial" in m["problem"]


def test_bench_conditions_are_controllers(tmp_path: Path) -> None:
    m = one_problem(tmp_path, BENCH.replace('names = ["DF"]', 'names = ["unpowered"]')
                    .replace("amplitude_n = 250", "amplitude_n = 50").replace("frequency_hz = 0", "frequency_hz = 1")
                    .replace("duration_s = -3", "duration_s = 3"))
    assert m["path"] == "conditions.names" and "controller" in m["problem"]


def test_not_toml_at_all(tmp_path: Path) -> None:
    problems = problems_of(tmp_path, "description = \n")
    assert len(problems) == 1 and "not valid TOML" in problems[0]


def test_unknown_name_suggests_a_builtin() -> None:
    with pytest.raises(ProtocolError) as err:
        load_protocol("suit-stduy")
    assert "no such protocol, did you mean 'suit-study'?" in err.value.problems[0]


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ProtocolError) as err:
        load_protocol(str(tmp_path / "absent.toml"))
    assert "cannot read the file" in err.value.problems[0]


def test_spacing_tables(tmp_path: Path) -> None:
    p = parse_protocol(GOOD.replace("target_deg = [30, 60]", "target_deg = { linspace = [30, 90, 3] }"), "x")
    assert sorted({t.params["target_deg"] for t in p.expand(seed=0).trials}) == [30.0, 60.0, 90.0]
    m = one_problem(tmp_path, GOOD.replace("target_deg = [30, 60]", "target_deg = { linspace = [30, 90] }"))
    assert m["path"] == "blocks[0].reference.target_deg.linspace" and m["problem"] == "wrong form"


def test_the_readme_example_protocol_is_valid() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme[readme.index("<!-- section: protocols -->"):readme.index("<!-- end: protocols -->")]
    start = section.index("# my-task.toml")
    example = section[start:section.index("```", start)]
    e = parse_protocol(example, "my-task").expand(participant_number=1)
    assert sorted(e.condition_order) == ["DF", "IF"]
    assert len([t for t in e.trials if t.kind == "mjt"]) == 12


def test_absurd_repetitions_are_refused(tmp_path: Path) -> None:
    m = one_problem(tmp_path, GOOD.replace("repetitions = 2", "repetitions = 1000000000"))
    assert m["path"] == "blocks[0].repetitions" and "10000" in m["accepted"]


_values = st.one_of(
    st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6), st.booleans(),
    st.lists(st.one_of(st.integers(-5, 300), st.floats(-5, 300), st.text(max_size=3), st.sampled_from(["DF", "IF"]),
                       st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=2), st.integers(), max_size=1)),
             max_size=4),
    st.dictionaries(st.sampled_from(["linspace", "logspace", "x"]),
                    st.lists(st.one_of(st.integers(-5, 300), st.floats(-5, 300)), max_size=4), max_size=2),
)
_paths = st.sampled_from(
    [("description",), ("kind",), ("end_effector",), ("preview_s",), ("assistance",), ("seed",), ("rest_angle_deg",),
     ("approach_speed_deg_s",), ("conditions",), ("conditions", "names"), ("conditions", "order"),
     ("conditions", "rest_between_s"), ("blocks",), ("blocks", 0), ("blocks", 0, "trial"), ("blocks", 0, "scope"),
     ("blocks", 0, "repetitions"), ("blocks", 0, "shuffle"), ("blocks", 0, "controller"), ("blocks", 0, "condition"),
     ("blocks", 0, "skip_s"), ("blocks", 0, "skip_cycles"), ("blocks", 0, "rest_after_s"), ("blocks", 0, "reference"),
     ("blocks", 0, "reference", "target_deg"), ("blocks", 0, "reference", "start_deg"),
     ("blocks", 0, "reference", "peak_speed_deg_s"), ("blocks", 0, "reference", "hold_s"),
     ("blocks", 0, "reference", "frequency_hz"), ("blocks", 0, "reference", "duration_s"),
     ("blocks", 0, "reference", "offset_deg"), ("blocks", 0, "reference", "amplitude_deg"),
     ("blocks", 1, "reference"), ("blocks", 1, "skip_cycles"), ("blocks", 1, "scope"), ("unknown",)])


def _set(d: dict, path: tuple, value: object) -> None:
    """Put `value` at `path` if the path still exists (an earlier edit may have replaced its parent)."""
    target: object = d
    for key in path[:-1]:
        if isinstance(target, dict) and isinstance(key, str) and key in target:
            target = target[key]
        elif isinstance(target, list) and isinstance(key, int) and key < len(target):
            target = target[key]
        else:
            return
    last = path[-1]
    if isinstance(target, dict) and isinstance(last, str):
        target[last] = value
    elif isinstance(target, list) and isinstance(last, int) and last < len(target):
        target[last] = value


SINES = """\
description = "sines after a calibration"
kind = "suit"
end_effector = "suit"
[conditions]
names = ["unpowered"]
[[blocks]]
name = "sweep"
trial = "sine"
skip_cycles = 1
[blocks.reference]
frequency_hz = { linspace = [0.1, 1.0, 4] }
duration_s = [30, 20, 20, 20]
offset_deg = 50
amplitude_deg = 40
[[blocks]]
name = "calibration"
trial = "calibration"
scope = "once"
controller = "position"
"""


@settings(max_examples=300, deadline=None)
@given(base=st.sampled_from([GOOD, SINES]), edits=st.lists(st.tuples(_paths, _values), min_size=1, max_size=3))
def test_any_bad_value_gives_problems_never_an_exception(base: str, edits) -> None:
    d = copy.deepcopy(tomllib.loads(base))
    for path, value in edits:
        _set(d, path, value)
    try:
        protocol = protocol_from_dict(d, "fuzz")
    except ProtocolError as e:
        assert e.problems and all(p.startswith("fuzz: ") for p in e.problems)
        return
    expanded = protocol.expand(seed=1)
    assert all(t.duration_s > 0 for t in expanded.trials)
