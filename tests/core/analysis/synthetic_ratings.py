"""Ratings with a known structure: one latent dominance per gait, like the paper's study design."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from service.core.analysis import RatingsTable

# Paper section 3: 179 gaits (36 CMU, 24 ICT, 119 BML); a participant sees 6 CMU or ICT gaits or
# 12 BML gaits.
PAPER_DATASETS: dict[str, tuple[int, int]] = {"CMU": (36, 6), "ICT": (24, 6), "BML": (119, 12)}
# Item loadings on the latent dominance, signed like the paper's (submissive, withdrawn,
# dominant, confident), in rating points per standard deviation of dominance.
LOADINGS = np.array([-0.70, -0.90, 0.70, 0.85])


def latent_table(
    *,
    n_participants: int = 703,
    datasets: Mapping[str, tuple[int, int]] = PAPER_DATASETS,
    loadings: np.ndarray = LOADINGS,
    gait_item_sd: float = 0.2,
    answer_sd: float = 0.9,
    seed: int = 0,
) -> tuple[RatingsTable, np.ndarray]:
    """A table of integer answers round(3 + loading * d_g + u_{g,item} + e) clipped to 1..5.

    Participants are assigned to datasets in proportion to the trials the datasets need; each
    rates a random subset of one dataset's gaits. Returns the table and the latent d per gait.
    """
    rng = np.random.default_rng(seed)
    names = list(datasets)
    sizes = np.array([datasets[n][0] for n in names])
    per_person = np.array([datasets[n][1] for n in names])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    n_gaits = int(sizes.sum())
    latent = rng.normal(size=n_gaits)
    specific = rng.normal(scale=gait_item_sd, size=(n_gaits, 4))
    share = sizes / per_person
    choice = rng.choice(len(names), size=n_participants, p=share / share.sum())
    participant, gait = [], []
    for j, k in enumerate(choice):
        shown = starts[k] + rng.choice(sizes[k], size=per_person[k], replace=False)
        participant.append(np.full(shown.shape[0], j))
        gait.append(shown)
    p = np.repeat(np.concatenate(participant), 4)
    g = np.repeat(np.concatenate(gait), 4)
    item = np.tile(np.arange(4), p.shape[0] // 4)
    value = (
        3
        + loadings[item] * latent[g]
        + specific[g, item]
        + rng.normal(scale=answer_sd, size=p.shape)
    )
    rating = np.clip(np.rint(value), 1, 5).astype(np.int8)
    gait_ids = tuple(
        f"{names[int(np.searchsorted(starts, i, 'right')) - 1]}_{i:03d}" for i in range(n_gaits)
    )
    gait_datasets = tuple(i.split("_")[0] for i in gait_ids)
    table = RatingsTable(
        participant=p,
        gait=g,
        item=item,
        rating=rating,
        participant_ids=tuple(f"p{j:04d}" for j in range(n_participants)),
        gait_ids=gait_ids,
        gait_datasets=gait_datasets,
    )
    return table, latent
