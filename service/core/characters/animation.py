"""Algorithm 1, second half: the pose of each character at time t, for one or many characters."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.core.gait.gait import JOINT_INDEX, validate_frames

__all__ = ["GaitBank", "frame_index", "pose_at", "poses_at"]

_ROOT = JOINT_INDEX["root"]


def frame_index(t: ArrayLike, fps: ArrayLike, n_frames: ArrayLike) -> NDArray[np.intp]:
    """The frame shown at time t: floor(t * fps) mod T (METHOD.md section 5).

    Works elementwise on arrays; negative times wrap around like positive ones.
    """
    time = np.asarray(t, dtype=np.float64)
    if not np.isfinite(time).all():
        raise ValueError(f"t contains a non-finite time ({time!r}); expected finite seconds")
    raw = np.floor(time * np.asarray(fps, dtype=np.float64)).astype(np.int64)
    index: NDArray[np.intp] = np.mod(raw, np.asarray(n_frames, dtype=np.int64)).astype(np.intp)
    return index


def _rotation_about_y(headings: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) turning the character by ``headings`` radians about +y."""
    c, s = np.cos(headings), np.sin(headings)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack(
        [
            np.stack([c, zero, s], axis=-1),
            np.stack([zero, one, zero], axis=-1),
            np.stack([-s, zero, c], axis=-1),
        ],
        axis=-2,
    )


def _position(value: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}; expected {shape}")
    finite = np.isfinite(array)
    if not finite.all():
        where = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise ValueError(
            f"{name} contains a non-finite value ({float(array[where])!r}) at index {where}; "
            "expected finite numbers"
        )
    return array


def pose_at(
    frames: ArrayLike,
    fps: float,
    t: float,
    root_position: ArrayLike = (0.0, 0.0, 0.0),
    *,
    heading: float | None = None,
) -> NDArray[np.float64]:
    """One character's pose at time t: its frame, joints relative to the root, placed at a point.

    Parameters
    ----------
    frames : array_like, shape (T, 16, 3)
    fps : float
    t : float
        Seconds since the character started walking.
    root_position : array_like, shape (3,)
        Where the navigation step puts the root (pelvis), in metres, y up.
    heading : float, optional
        An addition: turns the pose by this many radians about +y around the root, for a
        navigation step that also supplies a walking direction. None keeps the captured facing.

    Returns
    -------
    ndarray, shape (16, 3)

    Notes
    -----
    Paper, Algorithm 1; METHOD.md section 5: with k = floor(t * fps) mod T,
    pose = R(heading) (G[k] - G[k, root]) + root_position, so the root lands exactly on
    ``root_position``.
    """
    gait, rate = validate_frames(frames, fps)
    k = int(frame_index(t, rate, gait.shape[0]))
    relative = gait[k] - gait[k, _ROOT]
    if heading is not None:
        angle = _position(heading, (), "heading")
        relative = relative @ _rotation_about_y(angle).T
    pose: NDArray[np.float64] = relative + _position(root_position, (3,), "root_position")
    return pose


@dataclass(frozen=True, eq=False)
class GaitBank:
    """Gaits packed for animating many characters at once.

    Every gait's frames are stored root-relative (joints minus that frame's root) in one
    (sum T, 16, 3) array, so a frame update is one gather and one add for all characters.
    Build it with ``GaitBank.from_gaits``.
    """

    relative_frames: NDArray[np.float64]
    offsets: NDArray[np.intp]
    lengths: NDArray[np.intp]
    fps: NDArray[np.float64]

    @classmethod
    def from_gaits(cls, gaits: Sequence[tuple[ArrayLike, float]]) -> GaitBank:
        """Pack ``(frames, fps)`` pairs; each is validated like a ``Gait``."""
        if len(gaits) == 0:
            raise ValueError("no gaits given; expected at least one (frames, fps) pair")
        parts, lengths, rates = [], [], []
        for frames, fps in gaits:
            array, rate = validate_frames(frames, fps)
            parts.append(array - array[:, _ROOT : _ROOT + 1])
            lengths.append(array.shape[0])
            rates.append(rate)
        length_array = np.asarray(lengths, dtype=np.intp)
        offsets = np.concatenate([[0], np.cumsum(length_array)[:-1]]).astype(np.intp)
        packed = np.ascontiguousarray(np.concatenate(parts))
        packed.setflags(write=False)
        return cls(packed, offsets, length_array, np.asarray(rates, dtype=np.float64))

    @property
    def n_gaits(self) -> int:
        return int(self.lengths.shape[0])


def poses_at(
    bank: GaitBank,
    gait_index: ArrayLike,
    t: ArrayLike,
    root_positions: ArrayLike,
    *,
    start_times: ArrayLike | None = None,
    headings: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """The poses of N characters at time t, vectorised (``pose_at`` for each, in one pass).

    Parameters
    ----------
    bank : GaitBank
    gait_index : array_like of int, shape (N,)
        Which gait of the bank each character walks with.
    t : float or array_like, shape (N,)
        The clock, in seconds.
    root_positions : array_like, shape (N, 3)
        Each character's root position from the navigation step.
    start_times : array_like, shape (N,), optional
        When each character started walking; its gait time is t - start. Default 0.
    headings : array_like, shape (N,), optional
        Radians about +y per character (see ``pose_at``).

    Returns
    -------
    ndarray, shape (N, 16, 3)
    """
    index = np.asarray(gait_index)
    if index.ndim != 1 or not np.issubdtype(index.dtype, np.integer):
        raise ValueError(
            f"gait_index has shape {index.shape} and dtype {index.dtype}; expected (N,) integers"
        )
    n = index.shape[0]
    if n and (index.min() < 0 or index.max() >= bank.n_gaits):
        raise ValueError(
            f"gait_index ranges over {int(index.min())}..{int(index.max())}; "
            f"expected 0..{bank.n_gaits - 1} (the bank holds {bank.n_gaits} gaits)"
        )
    roots = _position(root_positions, (n, 3), "root_positions")
    clock = np.broadcast_to(np.asarray(t, dtype=np.float64), (n,))
    if start_times is not None:
        clock = clock - _position(start_times, (n,), "start_times")
    k = frame_index(clock, bank.fps[index], bank.lengths[index]) + bank.offsets[index]
    poses: NDArray[np.float64] = bank.relative_frames[k]  # a fresh (N, 16, 3) array
    if headings is not None:
        rotations = _rotation_about_y(_position(headings, (n,), "headings"))
        # Row vectors: p' = R p for each joint is P R^T for the (16, 3) block of each character.
        poses = np.matmul(poses, rotations.transpose(0, 2, 1))
    poses += roots[:, None, :]
    return poses
