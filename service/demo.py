"""The ``demo`` study that ``demeanor serve`` seeds on an empty database.

Arranged like the paper's perception study (section 4.1): three datasets named after the
paper's sources, CMU (36 gaits, 6 per participant), ICT (24, 6) and BML (119, 12), 179 gaits in
all, each a synthetic walk (``service.core.gait.synth``) of 300 frames at 30 or 60 fps with
varied, seeded walker parameters (build, posture and motion). One attention check; open, ready
to take.
"""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from service.core.gait.synth import random_walker_params, synthesize_walk
from service.db.models.study import Study, StudyStatus
from service.db.repositories.study import count_studies
from service.studies.setup import DatasetSpec, add_gaits, create_study

__all__ = ["DEMO_DATASETS", "DEMO_RATES", "DEMO_SLUG", "create_demo_study", "seed_demo"]

DEMO_SLUG = "demo"
# (name, number of gaits, subset size per participant), as in the paper.
DEMO_DATASETS: tuple[tuple[str, int, int], ...] = (("CMU", 36, 6), ("ICT", 24, 6), ("BML", 119, 12))
DEMO_FRAMES = 300
# Capture rates of the walkers, drawn per walker: 300 frames last 10 s at 30 fps, 5 s at 60.
DEMO_RATES: tuple[float, ...] = (30.0, 60.0)


def seed_demo(
    session: Session,
    *,
    seed: int = 0,
    datasets: tuple[tuple[str, int, int], ...] = DEMO_DATASETS,
    n_frames: int = DEMO_FRAMES,
) -> Study | None:
    """Create the demo study when the database has no study at all; else do nothing (None)."""
    if count_studies(session) > 0:
        return None
    return create_demo_study(
        session, slug=DEMO_SLUG, seed=seed, datasets=datasets, n_frames=n_frames
    )


def create_demo_study(
    session: Session,
    *,
    slug: str = DEMO_SLUG,
    seed: int = 0,
    datasets: tuple[tuple[str, int, int], ...] = DEMO_DATASETS,
    n_frames: int = DEMO_FRAMES,
) -> Study:
    """An open study of seeded synthetic walkers under ``slug`` (the demo's recipe).

    Every walker gets ``random_walker_params``, a capture rate drawn from ``DEMO_RATES`` and a
    noise seed, all from one generator seeded with ``seed``: the same seed gives the same
    gaits. Recorded walks come at 30 to 120 fps, and their jerk (and, less, acceleration)
    features grow with the rate because differentiating capture noise amplifies it; a
    population captured at a single rate leaves recorded walks far outside the classifier's
    training range (QA item 1), so the demo mixes 30 and 60 fps.
    """
    study = create_study(
        session,
        slug=slug,
        title="How do these walks look? (demo)",
        description="A demonstration of Demeanor's perception study with synthetic walkers.",
        datasets=[DatasetSpec(name, subset) for name, _n, subset in datasets],
        status=StudyStatus.OPEN.value,
        completion_code="DEMO-COMPLETE",
    )
    rng = np.random.default_rng(seed)
    for name, n_gaits, subset in datasets:
        gaits = []
        for i in range(n_gaits):
            params = random_walker_params(rng)
            fps = float(rng.choice(DEMO_RATES))
            gait = synthesize_walk(
                params, n_frames=n_frames, fps=fps, seed=int(rng.integers(2**31))
            )
            gaits.append((f"{name}_{i + 1:03d}", gait))
        add_gaits(session, slug, name, gaits, subset_size=subset)
    return study
