"""Condition orders and trial shuffles, reproducible from a seed.

Random streams come from `random.Random` seeded with a string: Python
guarantees that `random()` gives the same sequence for the same seed on every
version and platform, and the shuffle below uses only `random()`, so a seed
recorded in an archive reproduces its order anywhere.
"""
from __future__ import annotations

import random
from typing import Sequence, TypeVar

T = TypeVar("T")

ORDERS = ("fixed", "random", "latin_square")


def stream(seed: int, *labels: object) -> random.Random:
    """An independent random stream for one use of the seed (e.g. one block of one condition)."""
    return random.Random("/".join([str(seed), *map(str, labels)]))


def shuffled(items: Sequence[T], rnd: random.Random) -> list[T]:
    """Fisher-Yates shuffle drawing only `rnd.random()` (stable across Python versions)."""
    out = list(items)
    for i in range(len(out) - 1, 0, -1):
        j = min(int(rnd.random() * (i + 1)), i)
        out[i], out[j] = out[j], out[i]
    return out


def balanced_latin_square(n: int) -> list[list[int]]:
    """Rows of a balanced Latin square (Williams 1949) for `n` conditions.

    Row r is ``(c_k + r) mod n`` with ``c = 0, 1, n-1, 2, n-2, ...``: every
    condition appears once in each position and every condition follows every
    other once. For odd `n` that needs the mirrored rows too, so there are 2n
    rows; over all rows each condition is equally often in each position.
    """
    if n < 1:
        return []
    first = [0]
    lo, hi = 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [row[::-1] for row in rows]
    return rows


def condition_order(
    conditions: Sequence[str], order: str, seed: int, participant_number: int | None
) -> tuple[str, ...]:
    """The order of the conditions for one session.

    - ``fixed``: as listed.
    - ``random``: shuffled with the seed.
    - ``latin_square``: row ``(participant - 1) mod rows`` of `balanced_latin_square`,
      so participants 1..rows form one cycle; without a participant number the
      row is drawn from the seed.
    """
    if order == "fixed" or len(conditions) < 2:
        return tuple(conditions)
    if order == "random":
        return tuple(shuffled(conditions, stream(seed, "conditions")))
    if order == "latin_square":
        rows = balanced_latin_square(len(conditions))
        if participant_number is None:
            row = rows[int(stream(seed, "latin_square").random() * len(rows)) % len(rows)]
        else:
            row = rows[(participant_number - 1) % len(rows)]
        return tuple(conditions[i] for i in row)
    raise ValueError(f"unknown order {order!r}; accepted: {', '.join(ORDERS)}")
