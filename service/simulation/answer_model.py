"""How a simulated participant answers: a latent dominance per gait, a bias per person, noise.

The model (documented in the README's ``demeanor simulate`` section too):

1. **Latent dominance of gait i**, from its own motion. Take four of the 29 features of
   METHOD.md section 3 (computed by ``service.core.gait.features.compute_features`` on the frames
   the participant API serves), standardise each against a reference population,
   ``z_k = (f_k - mean_k) / sd_k``, and combine them with fixed signs::

       S_i = - z[angle_neck_vertical_back]    # a slouched trunk reads as less dominant
             + z[angle_neck_head_back]        # a raised head (angle near 180 deg) more dominant
             + z[speed_head]                  # faster walkers (the head moves with the body)
             + z[stride_length]               # longer strides
       d_i = tanh(S_i / sd_S)                 # in (-1, 1)

   ``sd_S`` is the standard deviation of ``S`` over the reference population (the four cues are
   correlated, so it is not simply 2): ``S / sd_S`` has unit spread there, and ``tanh`` then
   spreads the gaits over the whole range instead of piling them up at -1 and 1. The reference
   population is, by default, 48 synthetic walkers of ``random_walker_params`` (seed 0), the same
   family the demo study's stimuli come from; a caller may pass any other ``FeatureScale``.
2. **Participant j** has a bias ``b_j ~ N(0, sd_bias)`` (default 0.15) shared by all their answers.
3. **Answer** to item a for gait i::

       rating = clip(round(3 + 2 * w_a * (d_i + b_j) + e), 1, 5),   e ~ N(0, sd_noise)

   with ``w = +1`` for dominant and confident and ``w = -1`` for submissive and withdrawn, and an
   independent ``e`` (default sd 0.6) per answer. An unknown item label gets ``w = 0`` (a neutral
   3 plus noise).
4. **Attention checks** are answered as instructed with probability ``attention_p`` (default
   0.97); otherwise every item gets a uniformly drawn wrong value.
5. **Watch time**: one full viewing of the clip (T / fps seconds) times ``U(1.0, 1.5)`` (replays,
   hesitation) plus a reaction time ``U(0.6, 2.5)`` seconds, in milliseconds.

Everything random goes through a ``numpy.random.Generator`` passed in, so a seeded run repeats.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from service.core.gait.features import FEATURE_NAMES, compute_features
from service.core.gait.synth import random_walker_params, synthesize_walk

__all__ = [
    "ITEM_WEIGHTS",
    "LATENT_FEATURES",
    "CrowdModel",
    "FeatureScale",
    "attention_answers",
    "latent_dominance",
    "likert_answers",
    "reference_scale",
    "watched_ms",
]

ITEM_WEIGHTS: dict[str, float] = {
    "submissive": -1.0,
    "withdrawn": -1.0,
    "dominant": 1.0,
    "confident": 1.0,
}

# (feature name, sign): the four cues of the latent dominance and their direction.
LATENT_FEATURES: tuple[tuple[str, float], ...] = (
    ("angle_neck_vertical_back", -1.0),
    ("angle_neck_head_back", 1.0),
    ("speed_head", 1.0),
    ("stride_length", 1.0),
)

LIKERT_MIN = 1
LIKERT_MAX = 5


@dataclass(frozen=True)
class FeatureScale:
    """Location and scale of the four latent-dominance features in a reference population."""

    mean: tuple[float, ...]
    sd: tuple[float, ...]
    combined_sd: float = 2.0

    def __post_init__(self) -> None:
        n = len(LATENT_FEATURES)
        if len(self.mean) != n or len(self.sd) != n:
            raise ValueError(
                f"FeatureScale needs {n} means and {n} standard deviations, got "
                f"{len(self.mean)} and {len(self.sd)}"
            )
        if not all(math.isfinite(s) and s > 0 for s in (*self.sd, self.combined_sd)):
            raise ValueError(
                f"standard deviations must be finite and > 0, got {self.sd} and "
                f"combined_sd={self.combined_sd}"
            )

    @classmethod
    def from_features(cls, rows: NDArray[np.float64]) -> FeatureScale:
        """Fit on an (n_gaits, 29) matrix of feature vectors (n_gaits >= 2)."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != len(FEATURE_NAMES) or rows.shape[0] < 2:
            raise ValueError(
                f"feature rows have shape {rows.shape}; expected (n_gaits >= 2, "
                f"{len(FEATURE_NAMES)})"
            )
        picked = rows[:, _latent_indices()]
        sd = picked.std(axis=0, ddof=1)
        # A feature that does not vary in the reference cannot be standardised; unit scale keeps
        # it from dividing by zero and leaves its (constant) contribution at zero.
        sd = np.where(sd > 1e-12, sd, 1.0)
        mean = picked.mean(axis=0)
        combined = ((picked - mean) / sd) @ _signs()
        combined_sd = float(combined.std(ddof=1))
        return cls(
            mean=tuple(float(v) for v in mean),
            sd=tuple(float(v) for v in sd),
            combined_sd=combined_sd if combined_sd > 1e-12 else 1.0,
        )


@dataclass(frozen=True)
class CrowdModel:
    """The crowd's parameters (see the module docstring)."""

    sd_bias: float = 0.15
    sd_noise: float = 0.6
    attention_p: float = 0.97

    def __post_init__(self) -> None:
        if not (self.sd_bias >= 0 and self.sd_noise >= 0):
            raise ValueError(
                f"sd_bias and sd_noise must be >= 0, got {self.sd_bias} and {self.sd_noise}"
            )
        if not 0.0 <= self.attention_p <= 1.0:
            raise ValueError(f"attention_p must be in [0, 1], got {self.attention_p}")


def _latent_indices() -> list[int]:
    return [FEATURE_NAMES.index(name) for name, _ in LATENT_FEATURES]


def _signs() -> NDArray[np.float64]:
    return np.array([sign for _, sign in LATENT_FEATURES])


def latent_dominance(features: NDArray[np.float64], scale: FeatureScale) -> float:
    """``d = tanh(sum_k sign_k (f_k - mean_k) / sd_k / combined_sd)`` for one feature vector."""
    features = np.asarray(features, dtype=np.float64)
    if features.shape != (len(FEATURE_NAMES),):
        raise ValueError(
            f"features have shape {features.shape}; expected ({len(FEATURE_NAMES)},)"
        )
    picked = features[_latent_indices()]
    z = (picked - np.array(scale.mean)) / np.array(scale.sd)
    return float(np.tanh(float(z @ _signs()) / scale.combined_sd))


@lru_cache(maxsize=4)
def reference_scale(n_walkers: int = 48, seed: int = 0) -> FeatureScale:
    """The default reference: ``n_walkers`` synthetic walkers drawn with ``seed``.

    Cached (the value is frozen and depends only on the arguments): every crowd of a process,
    one per benchmark run, would otherwise synthesise the 48 walkers again.
    """
    rng = np.random.default_rng(seed)
    rows = np.stack(
        [
            compute_features(synthesize_walk(random_walker_params(rng), seed=seed + k))
            for k in range(n_walkers)
        ]
    )
    return FeatureScale.from_features(rows)


def participant_bias(rng: np.random.Generator, model: CrowdModel) -> float:
    """``b_j ~ N(0, sd_bias)``."""
    return float(rng.normal(0.0, model.sd_bias)) if model.sd_bias > 0 else 0.0


def likert_answers(
    dominance: float,
    bias: float,
    items: Sequence[str],
    rng: np.random.Generator,
    model: CrowdModel,
) -> dict[str, int]:
    """``clip(round(3 + 2 w_a (d + b) + e), 1, 5)`` for each item a."""
    answers: dict[str, int] = {}
    for item in items:
        w = ITEM_WEIGHTS.get(item, 0.0)
        e = float(rng.normal(0.0, model.sd_noise)) if model.sd_noise > 0 else 0.0
        value = round(3.0 + 2.0 * w * (dominance + bias) + e)
        answers[item] = int(min(LIKERT_MAX, max(LIKERT_MIN, value)))
    return answers


def attention_answers(
    expected: Mapping[str, int], rng: np.random.Generator, model: CrowdModel
) -> dict[str, int]:
    """The instructed answers with probability ``attention_p``, else a wrong value per item."""
    if rng.random() < model.attention_p:
        return {item: int(value) for item, value in expected.items()}
    wrong: dict[str, int] = {}
    for item, value in expected.items():
        choices = [v for v in range(LIKERT_MIN, LIKERT_MAX + 1) if v != int(value)]
        wrong[item] = int(choices[int(rng.integers(len(choices)))])
    return wrong


def watched_ms(n_frames: int, fps: float, rng: np.random.Generator) -> int:
    """One viewing times U(1.0, 1.5) plus a reaction time U(0.6, 2.5) s, in milliseconds."""
    if n_frames < 1 or not fps > 0:
        raise ValueError(f"need n_frames >= 1 and fps > 0, got {n_frames} and {fps}")
    seconds = n_frames / fps * rng.uniform(1.0, 1.5) + rng.uniform(0.6, 2.5)
    return round(seconds * 1000.0)
