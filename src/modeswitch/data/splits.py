"""A stratified split of episodes: each class gives about the same share to the second part.

The intention recogniser's validation split and the trajectory predictor's held-out split use it
with different rules for small classes (``keep_one``), each the rule it always had.
"""

from __future__ import annotations

import numpy as np


def stratified_split(
    labels: np.ndarray, fraction: float, rng: np.random.Generator, *, keep_one: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(kept, held out) sorted indices; each class's members are shuffled by ``rng`` and the
    first ``held_out_count`` of them held out."""
    held: list[int] = []
    for c in np.unique(labels):
        members = rng.permutation(np.flatnonzero(labels == c))
        held.extend(members[: held_out_count(len(members), fraction, keep_one)].tolist())
    held_idx = np.array(sorted(held), dtype=np.int64)
    return np.setdiff1d(np.arange(len(labels)), held_idx), held_idx


def held_out_count(members: int, fraction: float, keep_one: bool) -> int:
    """How many of a class's ``members`` are held out: round(fraction * members), and

    - ``keep_one=False`` (the recogniser's rule): a class of one member is never held out, a
      class of two or more gives at least one when ``fraction > 0``, and may give all of them;
    - ``keep_one=True`` (the trajectory predictor's rule): a class of two or more gives at least
      one and keeps at least one, whatever the fraction; a class of one member is rounded like
      any other.
    """
    count = round(fraction * members)
    if keep_one:
        return min(max(count, 1), members - 1) if members >= 2 else count
    if members < 2:
        return 0
    return max(count, 1) if fraction > 0 else count
