"""The protocol file format (TOML): parsing and validation into a `Protocol`.

Every problem in a file is collected and reported at once as
``FILE: key.path: problem (got X; accepted Y)``; nothing is built from an
invalid file. The format is documented in the README (section protocols).
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from protocols.randomisation import ORDERS
from protocols.trial import (KINDS, MAX_ANGLE_DEG, MAX_ANGULAR_SPEED_DEG_S, MAX_CABLE_SPEED_M_S, MAX_FREQUENCY_HZ,
                             REQUIRED, RIG_MAX_FORCE_N, ParamSpec)

if TYPE_CHECKING:
    from protocols.expansion import ExpandedProtocol

PROTOCOL_KINDS = ("bench", "pendulum", "suit")
END_EFFECTORS = ("fixed", "friction_weight", "pendulum", "suit")
EFFECTORS_BY_KIND = {"bench": ("fixed", "friction_weight"), "pendulum": ("pendulum",), "suit": ("suit",)}
CONDITIONS = ("unpowered", "DF", "DFF", "IF")
BLOCK_CONTROLLERS = ("position", "speed", "open_force")
SCOPES = ("once", "each_condition")
SPACINGS = ("linspace", "logspace")
MAX_COUNT = 10_000  # repetitions, cycles, spaced values: beyond this a file is a mistake, not a session

TOP_KEYS = ("description", "kind", "end_effector", "preview_s", "assistance", "seed", "rest_angle_deg",
            "approach_speed_deg_s", "conditions", "blocks")
CONDITION_KEYS = ("names", "order", "rest_between_s", "rest_cue")
BLOCK_KEYS = ("name", "trial", "scope", "repetitions", "shuffle", "controller", "condition", "skip_s",
              "skip_cycles", "rest_after_s", "reference")


class ProtocolError(ValueError):
    """A protocol that cannot be loaded or expanded; `problems` lists every problem found."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class BlockSpec:
    """One `[[blocks]]` table: trials of one kind, `varied` params zipped into one trial per element."""

    name: str
    trial: str
    scope: str
    repetitions: int
    shuffle: bool
    controller: str | None
    condition: str | None
    skip_s: float
    skip_cycles: int
    rest_after_s: float
    fixed: Mapping[str, Any]
    varied: Mapping[str, tuple[Any, ...]]

    def combinations(self) -> list[dict[str, Any]]:
        """The block's distinct trials (one repetition), in file order."""
        n = len(next(iter(self.varied.values()))) if self.varied else 1
        return [{**self.fixed, **{k: v[i] for k, v in self.varied.items()}} for i in range(n)]


@dataclass(frozen=True)
class Protocol:
    """A parsed, validated protocol file. `expand()` turns it into concrete trials."""

    name: str
    kind: str
    end_effector: str
    description: str
    conditions: tuple[str, ...]
    preview_s: float
    source_path: Path | None
    source_text: str
    order: str = "fixed"
    rest_between_s: float = 0.0
    rest_cue: str = "Rest: relax your arm"
    assistance: float = 0.75
    seed: int | None = None
    rest_angle_deg: float = 0.0
    approach_speed_deg_s: float = 30.0
    blocks: tuple[BlockSpec, ...] = field(default=())

    def expand(
        self, participant_number: int | None = None, seed: int | None = None, conditions: Sequence[str] | None = None
    ) -> "ExpandedProtocol":
        """Concrete trials for one session; see `protocols.expansion.expand`."""
        from protocols.expansion import expand

        return expand(self, participant_number=participant_number, seed=seed, conditions=conditions)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _type_name(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a table"}.get(type(v), type(v).__name__)


class _Checker:
    """Collects problems for one file."""

    def __init__(self, label: str):
        self.label = label
        self.problems: list[str] = []
        self.suggested: set[str] = set()  # paths offered as "did you mean": not reported again as missing

    def bad(self, path: str, problem: str, got: Any, accepted: str) -> None:
        self.problems.append(f"{self.label}: {path}: {problem} (got {got!r}; accepted {accepted})")

    def missing(self, path: str, accepted: str) -> None:
        if path in self.suggested:
            return
        self.problems.append(f"{self.label}: {path}: missing (accepted {accepted})")

    def keys(self, table: Mapping[str, Any], allowed: Sequence[str], prefix: str) -> None:
        for key in table:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
                hint = f", did you mean {close[0]!r}?" if close else ""
                if close and close[0] not in table:
                    self.suggested.add(f"{prefix}{close[0]}")
                self.bad(f"{prefix}{key}", f"unknown key{hint}", key, "keys " + ", ".join(allowed))

    def table(self, d: Mapping[str, Any], key: str, path: str) -> dict[str, Any] | None:
        v = d.get(key)
        if v is None:
            return None
        if not isinstance(v, dict):
            self.bad(path, f"wrong type, {_type_name(v)}", v, "a table")
            return None
        return v

    def string(self, d: Mapping[str, Any], key: str, path: str, choices: Sequence[str] | None = None,
               default: Any = REQUIRED) -> Any:
        if key not in d:
            if default is REQUIRED:
                self.missing(path, "one of " + ", ".join(choices) if choices else "a string")
            return None if default is REQUIRED else default
        v = d[key]
        if not isinstance(v, str):
            self.bad(path, f"wrong type, {_type_name(v)}", v, "one of " + ", ".join(choices) if choices else "a string")
            return None
        if choices is not None and v not in choices:
            close = difflib.get_close_matches(v, choices, n=1, cutoff=0.6)
            hint = f", did you mean {close[0]!r}?" if close else ""
            self.bad(path, f"not a known value{hint}", v, "one of " + ", ".join(choices))
            return None
        return v

    def number(self, d: Mapping[str, Any], key: str, path: str, check: str, default: Any = REQUIRED) -> Any:
        if key not in d:
            if default is REQUIRED:
                self.missing(path, _ACCEPTED[check])
            return None if default is REQUIRED else default
        return self.value(d[key], path, check)

    def value(self, v: Any, path: str, check: str) -> Any:
        """Check one scalar against a ParamSpec check; None when bad."""
        accepted = _ACCEPTED[check]
        if check == "text":
            if not isinstance(v, str):
                self.bad(path, f"wrong type, {_type_name(v)}", v, accepted)
                return None
            return v
        if check == "bool":
            if not isinstance(v, bool):
                self.bad(path, f"wrong type, {_type_name(v)}", v, accepted)
                return None
            return v
        if not _is_number(v):
            self.bad(path, f"wrong type, {_type_name(v)}" if not isinstance(v, float) else "not a finite number",
                     v, accepted)
            return None
        if check in ("count", "int", "seed") and not isinstance(v, int):
            self.bad(path, "not a whole number", v, accepted)
            return None
        ok = {
            "angle": 0 <= v <= MAX_ANGLE_DEG,
            "force": 0 <= v <= RIG_MAX_FORCE_N,
            "positive": v > 0,
            "nonneg": v >= 0,
            "speed": 0 < v <= MAX_CABLE_SPEED_M_S,
            "frequency": 0 < v <= MAX_FREQUENCY_HZ,
            "angular_speed": 0 < v <= MAX_ANGULAR_SPEED_DEG_S,
            "count": 1 <= v <= MAX_COUNT,
            "int": v >= 0,
            "seed": v >= 0,
            "fraction": 0 <= v <= 1,
        }[check]
        if not ok:
            self.bad(path, "out of range", v, accepted)
            return None
        return int(v) if check in ("count", "int", "seed") else float(v)


_ACCEPTED = {
    "angle": f"an angle from 0 to {MAX_ANGLE_DEG:g} deg",
    "force": f"a force from 0 to {RIG_MAX_FORCE_N:g} N (the rig's continuous limit)",
    "positive": "a number > 0",
    "nonneg": "a number >= 0",
    "speed": f"a speed > 0 and <= {MAX_CABLE_SPEED_M_S:g} m/s",
    "frequency": f"a frequency > 0 and <= {MAX_FREQUENCY_HZ:g} Hz",
    "angular_speed": f"a speed > 0 and <= {MAX_ANGULAR_SPEED_DEG_S:g} deg/s",
    "count": f"a whole number from 1 to {MAX_COUNT}",
    "int": "a whole number >= 0",
    "seed": "a whole number >= 0",
    "fraction": "a fraction from 0 to 1",
    "text": "a string",
    "bool": "true or false",
}


def _reference(c: _Checker, ref: dict[str, Any], kind: str, path: str) -> tuple[dict[str, Any], dict[str, tuple]]:
    specs: Mapping[str, ParamSpec] = KINDS[kind].params
    c.keys(ref, list(specs), f"{path}.")
    fixed: dict[str, Any] = {}
    varied: dict[str, tuple] = {}
    for key, spec in specs.items():
        p = f"{path}.{key}"
        if key not in ref:
            if spec.default is REQUIRED:
                c.missing(p, _ACCEPTED[spec.check] + f" ({spec.help})" if spec.help else _ACCEPTED[spec.check])
            else:
                fixed[key] = spec.default
            continue
        v = ref[key]
        if isinstance(v, dict):
            values = _spaced(c, v, p, spec.check)
        elif isinstance(v, list):
            if not v:
                c.bad(p, "empty list", v, "a value, a non-empty list of values, or {linspace|logspace = [first, last, count]}")
                continue
            values = [c.value(x, f"{p}[{i}]", spec.check) for i, x in enumerate(v)]
        else:
            fixed[key] = c.value(v, p, spec.check)
            continue
        if values is not None:
            varied[key] = tuple(values)
    lengths = {k: len(v) for k, v in varied.items()}
    if len(set(lengths.values())) > 1:
        c.bad(path, "lists of different lengths (one trial per element, so they must match)",
              lengths, "lists of equal length")
        varied = {}
    return fixed, varied


def _spaced(c: _Checker, v: dict[str, Any], path: str, check: str) -> list[Any] | None:
    c.keys(v, SPACINGS, f"{path}.")
    if len(v) != 1 or next(iter(v)) not in SPACINGS:
        if len(v) != 1:
            c.bad(path, "a spacing table needs exactly one key", v, "{linspace = [first, last, count]} or {logspace = ...}")
        return None
    how, arg = next(iter(v.items()))
    accepted = f"[first, last, count] with count a whole number from 2 to {MAX_COUNT}"
    if not (isinstance(arg, list) and len(arg) == 3 and _is_number(arg[0]) and _is_number(arg[1])
            and isinstance(arg[2], int) and not isinstance(arg[2], bool) and 2 <= arg[2] <= MAX_COUNT):
        c.bad(f"{path}.{how}", "wrong form", arg, accepted)
        return None
    first, last, n = float(arg[0]), float(arg[1]), int(arg[2])
    if how == "logspace" and (first <= 0 or last <= 0):
        c.bad(f"{path}.{how}", "logspace needs positive ends", arg, "first > 0 and last > 0")
        return None
    step = [first + (last - first) * k / (n - 1) for k in range(n)] if how == "linspace" else \
        [first * (last / first) ** (k / (n - 1)) for k in range(n)]
    out = [c.value(x, f"{path}.{how}", check) for x in step[:1] + step[-1:]]
    # 12 significant digits: 0.05 + 0.95 * 2 / 19 is then exactly the 0.15 a person would write
    return None if None in out else [float(f"{x:.12g}") for x in step]


def _block(c: _Checker, b: Any, i: int, has_conditions: bool, kind: str | None) -> BlockSpec | None:
    path = f"blocks[{i}]"
    if not isinstance(b, dict):
        c.bad(path, f"wrong type, {_type_name(b)}", b, "a [[blocks]] table")
        return None
    n0 = len(c.problems)
    c.keys(b, BLOCK_KEYS, f"{path}.")
    name = c.string(b, "name", f"{path}.name")
    trial = c.string(b, "trial", f"{path}.trial", tuple(KINDS))
    scope = c.string(b, "scope", f"{path}.scope", SCOPES, "each_condition" if has_conditions else "once")
    if scope == "each_condition" and not has_conditions:
        c.bad(f"{path}.scope", "no [conditions] in this file", scope, "'once', or add [conditions]")
    repetitions = c.number(b, "repetitions", f"{path}.repetitions", "count", 1)
    shuffle = c.value(b["shuffle"], f"{path}.shuffle", "bool") if "shuffle" in b else False
    controller = c.string(b, "controller", f"{path}.controller", BLOCK_CONTROLLERS, None)
    condition = c.string(b, "condition", f"{path}.condition", CONDITIONS, None)
    if condition is not None and scope == "each_condition":
        c.bad(f"{path}.condition", "a per-condition block takes its condition from [conditions]", condition,
              "condition only in blocks with scope = 'once'")
    if condition == "unpowered" and kind == "bench":
        c.bad(f"{path}.condition", "on the bench a condition is a controller", condition, "DF, DFF or IF")
    skip_s = c.number(b, "skip_s", f"{path}.skip_s", "nonneg", 0.0)
    skip_cycles = c.number(b, "skip_cycles", f"{path}.skip_cycles", "int", 0)
    if "skip_s" in b and "skip_cycles" in b:
        c.bad(f"{path}.skip_cycles", "both skip_s and skip_cycles given", b["skip_cycles"], "one of them")
    if trial is not None and "skip_cycles" in b and KINDS[trial].cycle_s is None:
        c.bad(f"{path}.skip_cycles", f"trials of kind {trial!r} have no cycles", b["skip_cycles"],
              "skip_cycles only for " + ", ".join(k for k, v in KINDS.items() if v.cycle_s) + "; use skip_s")
    rest_after_s = c.number(b, "rest_after_s", f"{path}.rest_after_s", "nonneg", 0.0)
    ref = c.table(b, "reference", f"{path}.reference")
    if ref is None and "reference" not in b:
        ref = {}
    fixed, varied = ({}, {}) if trial is None or ref is None else _reference(c, ref, trial, f"{path}.reference")
    if len(c.problems) > n0:
        return None
    spec = BlockSpec(name, trial, scope, repetitions, shuffle, controller, condition, skip_s, skip_cycles,
                     rest_after_s, MappingProxyType(fixed), MappingProxyType(varied))
    _check_trials(c, spec, path)
    return spec if len(c.problems) == n0 else None


def _check_trials(c: _Checker, spec: BlockSpec, path: str) -> None:
    """Cross-parameter checks and the analysed span, for every distinct trial of the block."""
    kind = KINDS[spec.trial]
    seen: set[str] = set()
    for i, params in enumerate(spec.combinations()):
        for key, problem, accepted in kind.checks(params):
            where = f"{path}.reference.{key}" + (f"[{i}]" if key in spec.varied else "")
            if where not in seen:
                seen.add(where)
                c.bad(where, problem, params[key], accepted)
        duration_s = kind.duration_s(params)
        skipped_s = spec.skip_s + (spec.skip_cycles * kind.cycle_s(params) if kind.cycle_s else 0.0)
        if skipped_s >= duration_s and f"{path}.skip" not in seen:
            seen.add(f"{path}.skip")
            key = "skip_cycles" if spec.skip_cycles else "skip_s"
            c.bad(f"{path}.{key}", f"skips the whole trial (trial {i} lasts {duration_s:g} s)",
                  getattr(spec, key), "less than the trial's duration")


def parse_protocol(text: str, name: str, source_path: Path | None = None) -> Protocol:
    """Parse and validate protocol TOML `text`; raises `ProtocolError` listing every problem."""
    label = str(source_path) if source_path is not None else name
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ProtocolError([f"{label}: not valid TOML: {e}"]) from None
    return protocol_from_dict(d, name, source_path, text)


def protocol_from_dict(d: Mapping[str, Any], name: str, source_path: Path | None = None, source_text: str = "") -> Protocol:
    """Validate an already-parsed protocol table (what `tomllib` returns); raises `ProtocolError`."""
    c = _Checker(str(source_path) if source_path is not None else name)
    if not isinstance(d, Mapping):
        raise ProtocolError([f"{c.label}: (top): wrong type, {_type_name(d)} (got {d!r}; accepted a table)"])
    c.keys(d, TOP_KEYS, "")
    description = c.string(d, "description", "description")
    kind = c.string(d, "kind", "kind", PROTOCOL_KINDS)
    end_effector = c.string(d, "end_effector", "end_effector", END_EFFECTORS)
    if kind and end_effector and end_effector not in EFFECTORS_BY_KIND[kind]:
        c.bad("end_effector", f"does not fit kind = {kind!r}", end_effector, " or ".join(EFFECTORS_BY_KIND[kind]))
    preview_s = c.number(d, "preview_s", "preview_s", "nonneg", 2.0)
    assistance = c.number(d, "assistance", "assistance", "fraction", 0.75)
    seed = c.number(d, "seed", "seed", "seed", None)
    rest_angle_deg = c.number(d, "rest_angle_deg", "rest_angle_deg", "angle", 0.0)
    approach_speed = c.number(d, "approach_speed_deg_s", "approach_speed_deg_s", "angular_speed", 30.0)

    names: tuple[str, ...] = ()
    order, rest_between_s, rest_cue = "fixed", 0.0, "Rest: relax your arm"
    cond = c.table(d, "conditions", "conditions")
    if cond is not None:
        c.keys(cond, CONDITION_KEYS, "conditions.")
        raw = cond.get("names")
        if raw is None:
            c.missing("conditions.names", "a list of " + ", ".join(CONDITIONS))
        elif not isinstance(raw, list) or not raw:
            c.bad("conditions.names", "not a non-empty list", raw, "a list of " + ", ".join(CONDITIONS))
        else:
            ok = [c.string({"x": x}, "x", f"conditions.names[{i}]", CONDITIONS) for i, x in enumerate(raw)]
            if all(isinstance(x, str) for x in raw) and len(set(raw)) != len(raw):
                c.bad("conditions.names", "a condition is listed twice", raw, "each condition once")
            if kind == "bench" and "unpowered" in raw:
                c.bad("conditions.names", "on the bench a condition is a controller", raw, "DF, DFF, IF")
            if None not in ok:
                names = tuple(ok)
        order = c.string(cond, "order", "conditions.order", ORDERS, "fixed") or "fixed"
        rest_between_s = c.number(cond, "rest_between_s", "conditions.rest_between_s", "nonneg", 0.0)
        rest_cue = c.string(cond, "rest_cue", "conditions.rest_cue", None, rest_cue)

    blocks: list[BlockSpec] = []
    raw_blocks = d.get("blocks")
    if raw_blocks is None:
        c.missing("blocks", "one or more [[blocks]] tables")
    elif not isinstance(raw_blocks, list) or not raw_blocks:
        c.bad("blocks", "not a list of tables", raw_blocks, "one or more [[blocks]] tables")
    else:
        for i, b in enumerate(raw_blocks):
            spec = _block(c, b, i, cond is not None, kind)
            if spec is not None:
                blocks.append(spec)
    if c.problems:
        raise ProtocolError(c.problems)
    return Protocol(
        name=name, kind=kind, end_effector=end_effector, description=description, conditions=names,
        preview_s=preview_s, source_path=source_path, source_text=source_text, order=order,
        rest_between_s=rest_between_s, rest_cue=rest_cue, assistance=assistance, seed=seed,
        rest_angle_deg=rest_angle_deg, approach_speed_deg_s=approach_speed, blocks=tuple(blocks),
    )
