"""The features on every real BVH clip in ../shared/data: finite, and human gait cycles."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from service.core.gait import (
    FEATURE_NAMES,
    CleanupOptions,
    Gait,
    compute_features,
    compute_features_many,
    estimate_gait_cycle,
    load_gait,
)
from tests.conftest import SHARED_DATA

STRIDE = FEATURE_NAMES.index("stride_length")
CYCLE = FEATURE_NAMES.index("gait_cycle_time")


def _labels() -> list[dict[str, str]]:
    if not SHARED_DATA.is_dir():
        return []
    with (SHARED_DATA / "labels.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


LABELS = _labels()


def _cleanup(row: dict[str, str]) -> CleanupOptions | None:
    # The documented clean-up: the iClone takes start with a T-pose far from the walk, and the
    # 100STYLE takes include turns at the ends of the capture area.
    if row["skeleton"] == "cc_iclone":
        return CleanupOptions(drop_tpose=True)
    if row["skeleton"] == "100style":
        return CleanupOptions(drop_tpose=True, trim_straight=True)
    return None


@pytest.fixture(scope="module")
def raw_gaits(shared_data: Path) -> dict[str, Gait]:
    return {row["file"]: load_gait(shared_data / row["file"]) for row in LABELS}


@pytest.fixture(scope="module")
def cleaned_gaits(shared_data: Path) -> dict[str, Gait]:
    return {
        row["file"]: load_gait(shared_data / row["file"], cleanup=_cleanup(row)) for row in LABELS
    }


def test_every_clip_gives_29_finite_values(raw_gaits: dict[str, Gait]) -> None:
    assert len(raw_gaits) == 58
    features = compute_features_many(raw_gaits.values())
    assert features.shape == (58, 29)
    bad = [
        (file, FEATURE_NAMES[j])
        for file, row in zip(raw_gaits, features, strict=True)
        for j in np.flatnonzero(~np.isfinite(row))
    ]
    assert bad == []
    # Plausible magnitudes for human walks in metres: every clip moves and has a body.
    assert (features[:, FEATURE_NAMES.index("volume")] > 0.01).all()
    assert (features[:, FEATURE_NAMES.index("speed_head")] > 0.05).all()


WALKS = [
    row["file"]
    for row in LABELS
    if row["prior_dominance"] == "reference" or row["skeleton"] in {"cc_iclone", "100style"}
]


@pytest.mark.parametrize("file", WALKS)
def test_normal_walks_have_human_strides_and_cycles(
    file: str, cleaned_gaits: dict[str, Gait]
) -> None:
    gait = cleaned_gaits[file]
    f = compute_features(gait)
    assert 0.8 <= f[STRIDE] <= 2.0, f"{file}: stride {f[STRIDE]:.3f} m"
    assert 0.8 <= f[CYCLE] <= 1.6, f"{file}: cycle {f[CYCLE]:.3f} s"


def test_clips_longer_than_two_cycles_use_foot_strikes(cleaned_gaits: dict[str, Gait]) -> None:
    methods = {
        file: estimate_gait_cycle(gait).method
        for file, gait in cleaned_gaits.items()
        if gait.duration_s >= 3.0
    }
    assert len(methods) > 40
    assert set(methods.values()) == {"strikes"}


def test_the_one_second_clip_falls_back_to_the_foot_distance(
    cleaned_gaits: dict[str, Gait],
) -> None:
    # Bandai normal_002 has 31 frames, less than one gait cycle (README of shared/data).
    short = cleaned_gaits["bandai_namco/dataset-1/dataset-1_walk_normal_002.bvh"]
    assert short.n_frames == 31
    estimate = estimate_gait_cycle(short)
    assert estimate.method == "foot_distance"
    assert 0.8 <= estimate.stride_length <= 2.0
    assert 0.8 <= estimate.cycle_time <= 1.6
