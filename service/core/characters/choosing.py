"""Algorithm 1, first half: choose a labelled gait of the desired level meeting a requirement."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from service.core.gait.gait import JOINT_INDEX, validate_frames

__all__ = [
    "LEVELS5",
    "CandidateGait",
    "NoQualifyingGaitError",
    "Requirement",
    "choose_character_gait",
    "choose_character_gaits",
    "walking_speed",
]

LEVELS5: tuple[str, ...] = ("HS", "S", "N", "D", "HD")
_ROOT = JOINT_INDEX["root"]


def walking_speed(frames: NDArray[np.float64], fps: float) -> float:
    """Average horizontal speed of the root over the clip, in m/s.

    Notes
    -----
    v = |(p[T-1] - p[0]) projected on the ground (x, z)| * fps / (T - 1), the distance the
    pelvis travels between the first and last frame over the clip's duration (y is up). A
    gait captured walking on the spot or on a treadmill has a speed near 0.
    """
    root = frames[:, _ROOT]
    displacement = root[-1] - root[0]
    distance = float(np.hypot(displacement[0], displacement[2]))
    return distance * float(fps) / (frames.shape[0] - 1)


@dataclass(frozen=True, eq=False)
class CandidateGait:
    """A labelled gait that Algorithm 1 may choose.

    Parameters
    ----------
    id : str
        The gait's identifier (e.g. the stimulus ``gait_id``).
    level5 : str
        Its dominance level, one of HS, S, N, D, HD.
    fps : float
    frames : ndarray, shape (T, 16, 3)
        Validated like a ``Gait`` (metres, y up, canonical joint order); stored read-only.
    features : mapping of str to float
        Precomputed properties for requirements; ``walking_speed`` (m/s) is used by
        ``max_speed`` when present, else computed from the frames.
    """

    id: str
    level5: str
    fps: float
    frames: NDArray[np.float64]
    features: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.level5 not in LEVELS5:
            raise ValueError(
                f"gait {self.id!r} has level {self.level5!r}; expected one of {LEVELS5}"
            )
        frames, fps = validate_frames(self.frames, self.fps)
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "fps", fps)

    @property
    def walking_speed(self) -> float:
        """``features["walking_speed"]`` if given, else ``walking_speed(frames, fps)``."""
        given = self.features.get("walking_speed")
        return float(given) if given is not None else walking_speed(self.frames, self.fps)


Requirement = Callable[[CandidateGait], bool]
"""The paper's f(G): True when gait G may be used."""


class NoQualifyingGaitError(LookupError):
    """No candidate has the desired level and meets the requirement; the message says why."""


def _check_level(level: str) -> str:
    if level not in LEVELS5:
        raise ValueError(f"level is {level!r}; expected one of {LEVELS5}")
    return level


def choose_character_gait(
    candidates: Sequence[CandidateGait],
    level: str,
    *,
    requirement: Requirement | None = None,
    max_speed: float | None = None,
    seed: int | np.random.Generator | None = None,
) -> CandidateGait:
    """Pick a gait of the desired dominance level uniformly among those meeting the requirement.

    Parameters
    ----------
    candidates : sequence of CandidateGait
        The labelled gaits.
    level : {"HS", "S", "N", "D", "HD"}
        The desired level d.
    requirement : callable, optional
        f(G) -> bool; the gait must satisfy it.
    max_speed : float, optional
        Shorthand requirement: ``walking_speed <= max_speed`` (m/s). Combined with
        ``requirement`` by "and" when both are given.
    seed : int, numpy Generator or None
        The same seed and candidates give the same choice, whatever order the candidates come in.

    Returns
    -------
    CandidateGait

    Raises
    ------
    ValueError
        For an unknown level or a max_speed that is not a finite number >= 0.
    NoQualifyingGaitError
        When no gait qualifies, naming the level, the requirement and what is available.

    Notes
    -----
    Paper, section 4.3 and Algorithm 1; METHOD.md section 5:
    G = {G_i | d_i = d and f(G_i)}, then one element of G uniformly at random. Candidates are
    ordered by id before drawing so the choice depends only on the seed and the set of gaits.
    """
    _check_max_speed(max_speed)
    qualifying = _qualifying(candidates, level, requirement, max_speed)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    return qualifying[int(rng.integers(len(qualifying)))]


def _check_max_speed(max_speed: float | None) -> None:
    if max_speed is None:
        return
    if isinstance(max_speed, bool) or not isinstance(max_speed, int | float | np.number):
        raise ValueError(f"max_speed is {max_speed!r}; expected a number of m/s")
    if not np.isfinite(max_speed) or max_speed < 0:
        raise ValueError(f"max_speed is {max_speed!r}; expected a finite number >= 0 (m/s)")


def _qualifying(
    candidates: Sequence[CandidateGait],
    level: str,
    requirement: Requirement | None,
    max_speed: float | None,
) -> list[CandidateGait]:
    """G = {G_i | d_i = level and f(G_i)}, ordered by id; raises when it is empty."""
    _check_level(level)
    of_level = sorted((c for c in candidates if c.level5 == level), key=lambda c: c.id)
    qualifying = [
        c
        for c in of_level
        if (max_speed is None or c.walking_speed <= max_speed)
        and (requirement is None or requirement(c))
    ]
    if not qualifying:
        raise NoQualifyingGaitError(_explain(candidates, of_level, level, max_speed, requirement))
    return qualifying


def choose_character_gaits(
    candidates: Sequence[CandidateGait],
    levels: Sequence[str],
    *,
    requirement: Requirement | None = None,
    max_speed: float | None = None,
    seed: int | np.random.Generator | None = None,
) -> list[CandidateGait]:
    """``choose_character_gait`` for many characters at once, one desired level each.

    The qualifying set of each level is built once and all draws are made in one call, so a
    crowd of 10,000 characters is cheap. Each character's gait is uniform among the qualifying
    gaits of its level and the draws are independent, as with repeated single choices; the
    same seed gives the same list, though not draw-for-draw the same as calling
    ``choose_character_gait`` in a loop.

    Raises
    ------
    ValueError, NoQualifyingGaitError
        As ``choose_character_gait``, for the first level that has no qualifying gait.
    """
    wanted = list(levels)
    if not wanted:
        return []
    _check_max_speed(max_speed)
    pools = {
        level: _qualifying(candidates, level, requirement, max_speed)
        for level in dict.fromkeys(wanted)
    }
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    sizes = np.array([len(pools[level]) for level in wanted])
    draws = rng.integers(0, sizes)
    return [pools[level][int(i)] for level, i in zip(wanted, draws, strict=True)]


def _explain(
    candidates: Sequence[CandidateGait],
    of_level: Sequence[CandidateGait],
    level: str,
    max_speed: float | None,
    requirement: Requirement | None,
) -> str:
    if not of_level:
        present = sorted({c.level5 for c in candidates}, key=LEVELS5.index)
        levels = ", ".join(present) if present else "none"
        return (
            f"no gait is labelled {level} ({len(candidates)} labelled gaits; levels present: "
            f"{levels})"
        )
    asked = []
    if max_speed is not None:
        asked.append(f"walking speed <= {max_speed:g} m/s")
    if requirement is not None:
        asked.append("the given requirement")
    message = f"none of the {len(of_level)} gaits labelled {level} meets " + " and ".join(asked)
    if max_speed is not None:
        slowest = min(c.walking_speed for c in of_level)
        message += f" (the slowest walks at {slowest:.2f} m/s)"
    return message
