"""Properties of the balanced assignment policy (hypothesis) and hand-checked cases."""

from __future__ import annotations

import random
from datetime import UTC, datetime, timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.core.study.assignment import (
    DatasetState,
    allocate,
    apply_allocation,
    apply_release,
    choose_dataset,
    choose_gaits,
    dataset_load,
    is_abandoned,
    place_attention_checks,
)

# Datasets as (n_gaits, subset_size) pairs; stimulus ids are made unique across datasets.
datasets_strategy = st.lists(
    st.tuples(st.integers(1, 30), st.integers(1, 12)), min_size=1, max_size=4
)


def _initial_states(shape: list[tuple[int, int]]) -> tuple[dict[int, int], dict[int, list[int]]]:
    counts: dict[int, int] = {}
    members: dict[int, list[int]] = {}
    next_id = 0
    for dataset_id, (n, _k) in enumerate(shape):
        members[dataset_id] = list(range(next_id, next_id + n))
        for g in members[dataset_id]:
            counts[g] = 0
        next_id += n
    return counts, members


def _states(
    shape: list[tuple[int, int]], counts: dict[int, int], members: dict[int, list[int]]
) -> list[DatasetState]:
    return [
        DatasetState(d, k, {g: counts[g] for g in members[d]}) for d, (_n, k) in enumerate(shape)
    ]


def test_choose_gaits_takes_the_lowest_counts_hand_case() -> None:
    counts = {10: 0, 11: 0, 12: 1, 13: 2}
    chosen = choose_gaits(counts, 2, random.Random(0))
    assert sorted(chosen) == [10, 11]
    # Three needed: both zeros plus the single gait at one.
    assert sorted(choose_gaits(counts, 3, random.Random(0))) == [10, 11, 12]


def test_choose_gaits_never_returns_an_excluded_gait() -> None:
    counts = {1: 0, 2: 0, 3: 5}
    assert sorted(choose_gaits(counts, 3, random.Random(1), exclude={1})) == [2, 3]


def test_dataset_load_is_mean_allocations_per_gait() -> None:
    # CMU-like: 36 gaits, 6 taken once each -> 6/36.
    state = DatasetState(1, 6, {g: (1 if g < 6 else 0) for g in range(36)})
    assert dataset_load(state) == pytest.approx(1 / 6)
    assert dataset_load(DatasetState(2, 6, {})) == float("inf")


def test_choose_dataset_prefers_the_lower_load_relative_to_size() -> None:
    cmu = DatasetState(1, 6, {g: (1 if g < 6 else 0) for g in range(36)})  # load 1/6
    bml = DatasetState(2, 12, {g: (1 if g < 100 + 12 else 0) for g in range(100, 219)})  # 12/119
    assert choose_dataset([cmu, bml], random.Random(0)).dataset_id == 2


def test_choose_dataset_refuses_when_no_dataset_has_gaits() -> None:
    with pytest.raises(ValueError, match="no dataset has any gait"):
        choose_dataset([DatasetState(7, 3, {})], random.Random(0))


def test_dataset_state_names_bad_inputs() -> None:
    with pytest.raises(ValueError, match="subset_size 0"):
        DatasetState(3, 0, {1: 0})
    with pytest.raises(ValueError, match="negative counts"):
        DatasetState(3, 1, {1: -1})


@settings(max_examples=60, deadline=None)
@given(shape=datasets_strategy, n_participants=st.integers(1, 60), seed=st.integers(0, 2**32))
def test_counts_within_a_dataset_never_differ_by_more_than_one(
    shape: list[tuple[int, int]], n_participants: int, seed: int
) -> None:
    counts, members = _initial_states(shape)
    rng = random.Random(seed)
    max_ratio = max(min(k, n) / n for n, k in shape)
    for _ in range(n_participants):
        states = _states(shape, counts, members)
        allocation = allocate(states, 1, rng)
        counts = apply_allocation(counts, allocation.stimulus_ids)
        for d in members:
            values = [counts[g] for g in members[d]]
            assert max(values) - min(values) <= 1
        loads = [dataset_load(s) for s in _states(shape, counts, members)]
        # Datasets stay within one participant's worth of load of each other.
        assert max(loads) - min(loads) <= max_ratio + 1e-12


@settings(max_examples=60, deadline=None)
@given(shape=datasets_strategy, n_checks=st.integers(0, 3), seed=st.integers(0, 2**32))
def test_an_allocation_never_repeats_a_gait_and_has_the_subset_size(
    shape: list[tuple[int, int]], n_checks: int, seed: int
) -> None:
    counts, members = _initial_states(shape)
    allocation = allocate(_states(shape, counts, members), n_checks, random.Random(seed))
    rated = allocation.stimulus_ids
    n, k = shape[allocation.dataset_id]
    assert len(rated) == len(set(rated)) == min(n, k)
    assert set(rated) <= set(members[allocation.dataset_id])
    kinds = [t.kind for t in allocation.trials]
    assert kinds.count("rating") == len(rated)
    assert kinds.count("attention_check") == n_checks
    assert [t.stimulus_id for t in allocation.trials if t.kind == "rating"] == list(rated)
    checks = [t for t in allocation.trials if t.kind == "attention_check"]
    assert [t.check_index for t in checks] == list(range(n_checks))
    spare = len(members[allocation.dataset_id]) - len(rated)
    if spare >= n_checks:
        # With enough other gaits, a check never re-shows a rated gait nor repeats itself.
        check_gaits = [t.stimulus_id for t in checks]
        assert not set(check_gaits) & set(rated)
        assert len(set(check_gaits)) == len(check_gaits)
    if rated and n_checks:
        assert allocation.trials[0].kind == "rating"


@settings(max_examples=40, deadline=None)
@given(
    shape=datasets_strategy,
    events=st.lists(st.booleans(), min_size=1, max_size=60),
    seed=st.integers(0, 2**32),
)
def test_release_returns_gaits_and_counts_track_the_live_sessions(
    shape: list[tuple[int, int]], events: list[bool], seed: int
) -> None:
    """Random sign-ups (True) and abandonments (False) keep counts equal to the live holdings,
    and every new subset takes gaits no more allocated than any gait left out."""
    counts, members = _initial_states(shape)
    rng = random.Random(seed)
    live: list[tuple[int, ...]] = []
    for sign_up in events:
        if sign_up or not live:
            states = _states(shape, counts, members)
            allocation = allocate(states, 0, rng)
            before = {g: counts[g] for g in members[allocation.dataset_id]}
            left_out = [c for g, c in before.items() if g not in allocation.stimulus_ids]
            if left_out:
                assert max(before[g] for g in allocation.stimulus_ids) <= min(left_out)
            counts = apply_allocation(counts, allocation.stimulus_ids)
            live.append(allocation.stimulus_ids)
        else:
            released = live.pop(rng.randrange(len(live)))
            counts = apply_release(counts, released)
        expected = {g: 0 for g in counts}
        for held in live:
            for g in held:
                expected[g] += 1
        assert counts == expected


def test_release_refuses_to_go_below_zero() -> None:
    with pytest.raises(ValueError, match="gait 4 has count 0"):
        apply_release({4: 0}, [4])


@given(seed=st.integers(0, 2**32))
def test_the_same_seed_gives_the_same_allocation(seed: int) -> None:
    states = [
        DatasetState(1, 6, {g: g % 3 for g in range(36)}),
        DatasetState(2, 12, {g: g % 2 for g in range(100, 219)}),
    ]
    assert allocate(states, 1, random.Random(seed)) == allocate(states, 1, random.Random(seed))


def test_different_seeds_break_ties_differently() -> None:
    states = [DatasetState(1, 6, dict.fromkeys(range(36), 0))]
    outcomes = {allocate(states, 0, random.Random(s)).stimulus_ids for s in range(20)}
    assert len(outcomes) > 1


def test_attention_check_positions_skip_the_first_trial() -> None:
    for seed in range(50):
        positions = place_attention_checks(6, 2, random.Random(seed))
        assert len(set(positions)) == 2
        assert all(1 <= p <= 7 for p in positions)
    assert place_attention_checks(0, 1, random.Random(0)) == (0,)


def test_is_abandoned_uses_a_strict_timeout() -> None:
    now = datetime(2026, 12, 12, 14, 0, tzinfo=UTC)
    assert not is_abandoned(now - timedelta(minutes=30), now, 1800)
    assert is_abandoned(now - timedelta(minutes=30, seconds=1), now, 1800)
    with pytest.raises(ValueError, match="timeout_s is 0"):
        is_abandoned(now, now, 0)
