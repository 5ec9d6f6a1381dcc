"""Expansion: a protocol plus a participant number or seed gives the concrete trial list.

The same protocol, participant number and seed always give the same trials;
the seed used is part of the result, so an archived session can be expanded
again exactly.
"""
from __future__ import annotations

import secrets
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocols import trajectories as tj
from protocols.randomisation import condition_order, shuffled, stream
from protocols.trial import KINDS, Trial

if TYPE_CHECKING:
    from protocols.schema import BlockSpec, Protocol

APPROACH_HOLD_S = 1.0  # still time after an approach move, so the task starts from rest
APPROACH_MIN_DEG = 0.5  # smaller offsets between trials are not worth a move


@dataclass(frozen=True)
class ExpandedProtocol:
    """The concrete, ordered trials of one session."""

    protocol: "Protocol"
    seed: int
    participant_number: int | None
    condition_order: tuple[str, ...]
    trials: tuple[Trial, ...]
    total_duration_s: float

    def to_json(self) -> dict[str, Any]:
        """``{"protocol", "seed", "participant_number", "condition_order", "total_duration_s", "trials"}``."""
        return {
            "protocol": self.protocol.name,
            "seed": self.seed,
            "participant_number": self.participant_number,
            "condition_order": list(self.condition_order),
            "total_duration_s": self.total_duration_s,
            "trials": [t.to_json() for t in self.trials],
        }

    def reference_at(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Each time's reference from the trial running then (`t_s` from the session start),
        in that trial's unit (see `Trial.reference`); NaN before the first and after the last
        trial. Lets a preview look past the end of the current trial."""
        t = np.asarray(t_s, dtype=np.float64)
        out = np.full(t.shape, np.nan)
        if not self.trials:
            return out
        starts = np.array([tr.start_s for tr in self.trials])
        idx = np.searchsorted(starts, t, side="right") - 1
        inside = (idx >= 0) & (t < self.total_duration_s)
        for i in np.unique(idx[inside]):
            sel = inside & (idx == i)
            out[sel] = self.trials[i].reference_at(t[sel] - self.trials[i].start_s)
        return out

    def trial_at(self, t_s: float) -> Trial | None:
        """The trial running `t_s` seconds into the session (None before or after)."""
        for trial in self.trials:
            if trial.start_s <= t_s < trial.end_s:
                return trial
        return None


def resolve_seed(protocol: "Protocol", participant_number: int | None, seed: int | None) -> int:
    """The seed of a session: the one given, else the participant number, else the file's
    `seed`, else a fresh random one (recorded in the output either way)."""
    if seed is not None:
        return int(seed)
    if participant_number is not None:
        return int(participant_number)
    if protocol.seed is not None:
        return int(protocol.seed)
    return secrets.randbelow(2**31)


def expand(
    protocol: "Protocol",
    participant_number: int | None = None,
    seed: int | None = None,
    conditions: Sequence[str] | None = None,
) -> ExpandedProtocol:
    """Expand `protocol` into trials with start times.

    Blocks run in file order. Consecutive per-condition blocks form a group that
    runs once per condition, in the order given by `[conditions] order`, with a
    rest of `rest_between_s` before every condition but the first. `conditions`
    restricts or overrides the protocol's set (kept in the given order for
    ``fixed``). Raises `ProtocolError` for bad arguments.
    """
    from protocols.schema import CONDITIONS, ProtocolError

    label = protocol.name
    problems = []
    if participant_number is not None and (isinstance(participant_number, bool) or int(participant_number) < 1):
        problems.append(f"{label}: participant_number: out of range (got {participant_number!r}; accepted a whole number >= 1)")
    if seed is not None and (isinstance(seed, bool) or int(seed) < 0):
        problems.append(f"{label}: seed: out of range (got {seed!r}; accepted a whole number >= 0)")
    names = tuple(protocol.conditions)
    has_groups = any(b.scope == "each_condition" for b in protocol.blocks)
    if conditions is not None:
        allowed = tuple(c for c in CONDITIONS if not (protocol.kind == "bench" and c == "unpowered"))
        unknown = [c for c in conditions if c not in allowed]
        if unknown:
            problems.append(f"{label}: conditions: unknown condition (got {', '.join(map(repr, unknown))}; "
                            f"accepted {', '.join(allowed)})")
        elif not has_groups:
            problems.append(f"{label}: conditions: this protocol has no per-condition blocks "
                            f"(got {', '.join(map(repr, conditions))}; accepted none)")
        elif not conditions or len(set(conditions)) != len(conditions):
            problems.append(f"{label}: conditions: empty or repeated (got {list(conditions)!r}; accepted each condition once)")
        names = tuple(conditions)
    if problems:
        raise ProtocolError(problems)

    used_seed = resolve_seed(protocol, participant_number, seed)
    order = condition_order(names, protocol.order, used_seed, participant_number) if has_groups else ()

    planned = _plan(protocol, order, used_seed)
    rest = KINDS["rest"]

    trials: list[Trial] = []
    angle_deg = protocol.rest_angle_deg
    start_s = 0.0
    for index, (b, cond, params) in enumerate(planned):
        if b is None:
            following = next((c for bb, c, _ in planned[index + 1:] if bb is not None), None)
            trials.append(Trial(index, "rest", following, "rest", None, rest.reference, start_s,
                                rest.duration_s(params), 0.0, protocol.preview_s, {"cue": params["cue"]}))
            start_s += trials[-1].duration_s
            angle_deg = protocol.rest_angle_deg
            continue
        kind = KINDS[b.trial]
        params = {**params, **kind.derived(params)}
        approach_s = 0.0
        if b.trial == "rest":
            angle_deg = protocol.rest_angle_deg
        if kind.start_deg is not None:
            begin_deg = kind.start_deg(params)
            if abs(begin_deg - angle_deg) > APPROACH_MIN_DEG:
                move_s = tj.min_jerk_duration_s(begin_deg - angle_deg, protocol.approach_speed_deg_s)
                approach_s = move_s + APPROACH_HOLD_S
                params.update(approach_from_deg=float(angle_deg), approach_move_s=move_s, approach_s=approach_s)
            angle_deg = kind.end_deg(params)
        duration_s = approach_s + kind.duration_s(params)
        params.pop("duration_s", None)  # the trial's own field; for sines rounded up to whole cycles
        skipped_s = b.skip_s + (b.skip_cycles * kind.cycle_s(params) if kind.cycle_s else 0.0)
        trials.append(Trial(index, b.name, cond, b.trial, b.controller, kind.reference, start_s, duration_s,
                            approach_s + skipped_s, protocol.preview_s, params))
        start_s += duration_s
    return ExpandedProtocol(protocol, used_seed, participant_number, order, tuple(trials), start_s)


def _plan(protocol: "Protocol", order: tuple[str, ...], seed: int) -> list[tuple["BlockSpec | None", str | None, dict[str, Any]]]:
    """The session's trials in order as (block, condition, params); block None marks a rest."""
    planned: list[tuple["BlockSpec | None", str | None, dict[str, Any]]] = []

    def add_rest(duration_s: float) -> None:
        planned.append((None, None, {"duration_s": float(duration_s), "cue": protocol.rest_cue}))

    blocks = list(protocol.blocks)
    i = 0
    while i < len(blocks):
        if blocks[i].scope == "once":
            b = blocks[i]
            planned += [(b, b.condition, p) for p in _block_trials(b, seed, i, b.condition)]
            if b.rest_after_s > 0:
                add_rest(b.rest_after_s)
            i += 1
            continue
        j = i  # blocks i..j-1 form a group that runs once per condition
        while j < len(blocks) and blocks[j].scope == "each_condition":
            j += 1
        for ci, cond in enumerate(order):
            if ci > 0 and protocol.rest_between_s > 0:
                add_rest(protocol.rest_between_s)
            for k in range(i, j):
                b = blocks[k]
                planned += [(b, cond, p) for p in _block_trials(b, seed, k, cond)]
                if b.rest_after_s > 0:
                    add_rest(b.rest_after_s)
        i = j
    while planned and planned[-1][0] is None:  # a rest after the last task serves nobody
        planned.pop()
    return planned


def _block_trials(b: "BlockSpec", seed: int, block_index: int, condition: str | None) -> list[dict[str, Any]]:
    """One block's trials: every combination, `repetitions` times, shuffled across the block if asked."""
    items = [dict(p) for _ in range(b.repetitions) for p in b.combinations()]
    if b.shuffle:
        items = shuffled(items, stream(seed, "block", block_index, b.name, condition))
    return items
