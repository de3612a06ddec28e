"""Balanced assignment of datasets and gaits to participants (pure, seeded).

The paper (section 4.1; METHOD.md section 2) gives each participant one dataset and a random
subset of its gaits (6 of CMU's or ICT's, 12 of BML's). Here the subset is chosen so that every
gait collects the same number of raters:

* **Dataset.** The dataset with the lowest load, the mean allocations per gait
  :math:`L_d = \\frac{1}{n_d} \\sum_{g \\in d} c_g`, where :math:`c_g` counts the participants in
  progress or completed holding gait :math:`g`. This is "fewest allocations relative to need": a
  dataset of :math:`n_d` gaits needs :math:`n_d / k_d` participants per round of ratings, so
  equal loads mean equal rounds. Ties are broken at random.
* **Gaits.** The :math:`k_d` gaits with the smallest :math:`c_g`, ties broken at random, shown
  in a random order; never the same gait twice. If all counts of a dataset lie in
  :math:`\\{m, m+1\\}` they still do after any number of allocations, so counts differ by at
  most one beyond what :math:`k_d` forces (proof: when fewer than :math:`k` gaits sit at
  :math:`m`, all of them move to :math:`m+1` and the rest of the subset to :math:`m+2`).
* **Release.** An abandoned session gives its gaits back (their counts drop by one); the next
  allocations take the lowest counts first and restore the balance.

Attention checks are extra trials showing a gait of the same dataset that is not in the
participant's subset (one of the subset only when the dataset has no other), placed at random
positions after the first trial; they do not count as allocations.

The database layer supplies the counts, holds a per-study lock while it calls :func:`allocate`,
and writes the result; this module only decides.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

__all__ = [
    "Allocation",
    "DatasetState",
    "PlannedTrial",
    "allocate",
    "apply_allocation",
    "apply_release",
    "choose_dataset",
    "choose_gaits",
    "dataset_load",
    "is_abandoned",
    "place_attention_checks",
]


@dataclass(frozen=True)
class DatasetState:
    """A dataset's subset size and the allocation count of each of its gaits (by stimulus id)."""

    dataset_id: int
    subset_size: int
    counts: Mapping[int, int]

    def __post_init__(self) -> None:
        if self.subset_size < 1:
            raise ValueError(
                f"dataset {self.dataset_id} has subset_size {self.subset_size}; need >= 1"
            )
        negative = {k: v for k, v in self.counts.items() if v < 0}
        if negative:
            raise ValueError(f"dataset {self.dataset_id} has negative counts {negative}")


@dataclass(frozen=True)
class PlannedTrial:
    """One trial of an allocation: ``kind`` "rating" or "attention_check", its gait, and for a
    check the index of the study's attention-check definition it uses."""

    kind: str
    stimulus_id: int
    check_index: int | None = None


@dataclass(frozen=True)
class Allocation:
    """The outcome for one participant: a dataset, the rated gaits and the trial order."""

    dataset_id: int
    stimulus_ids: tuple[int, ...]
    trials: tuple[PlannedTrial, ...]


def dataset_load(state: DatasetState) -> float:
    """Mean allocations per gait, :math:`L_d = \\sum_g c_g / n_d` (``inf`` for an empty set)."""
    if not state.counts:
        return float("inf")
    return sum(state.counts.values()) / len(state.counts)


def choose_dataset(states: Sequence[DatasetState], rng: random.Random) -> DatasetState:
    """The non-empty dataset with the lowest :func:`dataset_load`, ties broken by ``rng``."""
    candidates = [s for s in states if s.counts]
    if not candidates:
        ids = [s.dataset_id for s in states]
        raise ValueError(f"no dataset has any gait to allocate (datasets {ids})")
    lowest = min(dataset_load(s) for s in candidates)
    tied = [s for s in candidates if dataset_load(s) == lowest]
    return tied[rng.randrange(len(tied))]


def choose_gaits(
    counts: Mapping[int, int],
    k: int,
    rng: random.Random,
    exclude: Iterable[int] = (),
) -> tuple[int, ...]:
    """The ``k`` gaits with the smallest counts (ties at random), in a random order.

    Gaits in ``exclude`` (already shown to this participant) are never chosen; fewer than ``k``
    are returned only when fewer remain.
    """
    if k < 0:
        raise ValueError(f"k is {k}; expected >= 0")
    excluded = set(exclude)
    pool = sorted(g for g in counts if g not in excluded)
    keyed = sorted(pool, key=lambda g: (counts[g], rng.random()))
    chosen = keyed[:k]
    rng.shuffle(chosen)
    return tuple(chosen)


def place_attention_checks(
    n_rating: int, n_checks: int, rng: random.Random
) -> tuple[int, ...]:
    """Positions (0-based, in the final sequence of ``n_rating + n_checks`` trials) of the checks.

    Never position 0 while there is a rating trial to show first; otherwise uniform.
    """
    if n_rating < 0 or n_checks < 0:
        raise ValueError(f"n_rating={n_rating}, n_checks={n_checks}; both must be >= 0")
    total = n_rating + n_checks
    first_allowed = 1 if n_rating > 0 else 0
    slots = list(range(first_allowed, total))
    return tuple(sorted(rng.sample(slots, n_checks)))


def allocate(
    states: Sequence[DatasetState], n_attention_checks: int, rng: random.Random
) -> Allocation:
    """Choose a dataset, its balanced subset of gaits, and the trial order with checks."""
    state = choose_dataset(states, rng)
    rated = choose_gaits(state.counts, state.subset_size, rng)
    others = [g for g in sorted(state.counts) if g not in set(rated)]
    check_gaits: list[int] = []
    for _ in range(n_attention_checks):
        pool = [g for g in others if g not in check_gaits] or list(rated)
        check_gaits.append(pool[rng.randrange(len(pool))])
    positions = set(place_attention_checks(len(rated), n_attention_checks, rng))
    trials: list[PlannedTrial] = []
    rated_iter = iter(rated)
    check_index = 0
    for position in range(len(rated) + n_attention_checks):
        if position in positions:
            trials.append(
                PlannedTrial("attention_check", check_gaits[check_index], check_index)
            )
            check_index += 1
        else:
            trials.append(PlannedTrial("rating", next(rated_iter)))
    return Allocation(state.dataset_id, rated, tuple(trials))


def apply_allocation(counts: Mapping[int, int], stimulus_ids: Iterable[int]) -> dict[int, int]:
    """Counts after a participant takes ``stimulus_ids`` (each +1)."""
    updated = dict(counts)
    for g in stimulus_ids:
        updated[g] = updated[g] + 1
    return updated


def apply_release(counts: Mapping[int, int], stimulus_ids: Iterable[int]) -> dict[int, int]:
    """Counts after an abandoned participant gives ``stimulus_ids`` back (each -1, never < 0)."""
    updated = dict(counts)
    for g in stimulus_ids:
        if updated[g] <= 0:
            raise ValueError(f"gait {g} has count {updated[g]}; nothing to release")
        updated[g] = updated[g] - 1
    return updated


def is_abandoned(last_active_at: datetime, now: datetime, timeout_s: float) -> bool:
    """True when the session's last activity is more than ``timeout_s`` seconds before ``now``."""
    if timeout_s <= 0:
        raise ValueError(f"timeout_s is {timeout_s}; expected > 0")
    return now - last_active_at > timedelta(seconds=timeout_s)
