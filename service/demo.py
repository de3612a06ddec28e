"""The ``demo`` study that ``demeanor serve`` seeds on an empty database.

Arranged like the paper's perception study (section 4.1): three datasets named after the
paper's sources, CMU (36 gaits, 6 per participant), ICT (24, 6) and BML (119, 12), 179 gaits in
all, each a synthetic walk (``service.core.gait.synth``) of 300 frames at 30 fps with varied,
seeded walker parameters. One attention check; open, ready to take.
"""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from service.core.gait.synth import random_walker_params, synthesize_walk
from service.db.models.study import Study, StudyStatus
from service.db.repositories.study import count_studies
from service.studies.setup import DatasetSpec, add_gaits, create_study

__all__ = ["DEMO_DATASETS", "DEMO_SLUG", "seed_demo"]

DEMO_SLUG = "demo"
# (name, number of gaits, subset size per participant), as in the paper.
DEMO_DATASETS: tuple[tuple[str, int, int], ...] = (("CMU", 36, 6), ("ICT", 24, 6), ("BML", 119, 12))
DEMO_FRAMES = 300
DEMO_FPS = 30.0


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
    study = create_study(
        session,
        slug=DEMO_SLUG,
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
            gait = synthesize_walk(
                params, n_frames=n_frames, fps=DEMO_FPS, seed=int(rng.integers(2**31))
            )
            gaits.append((f"{name}_{i + 1:03d}", gait))
        add_gaits(session, DEMO_SLUG, name, gaits, subset_size=subset)
    return study
