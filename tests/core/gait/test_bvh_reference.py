"""Our BVH forward kinematics against two independent references, on every shared BVH file.

1. ``bvhio`` (its own parser and its own hierarchy maths). bvhio computes in single precision
   (PyGLM ``vec3``/``quat`` are float32), so its world positions carry float32 rounding: about
   1e-7 to 6e-7 of the largest coordinate in a file (e.g. 2.5e-4 cm on a Bandai take whose
   coordinates reach 400 cm). The check is therefore ``|ours - bvhio| <= 1e-6 * scale`` with
   ``scale`` the file's largest absolute coordinate: one part in a million of the skeleton's
   units, relative. bvhio animates one frame at a time in Python, so it sees a dense, evenly
   spaced sample of 60 frames per file (first and last included), written to a temporary BVH.
2. A float64 reference built on ``scipy.spatial.transform.Rotation`` (intrinsic Euler angles in
   the channel order, composed joint by joint), on ALL frames and all joints including End
   Sites, where the agreement must be 1e-6 of the skeleton's units absolute.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.core.gait.bvh import POSITION_CHANNELS, BvhMotion, read_bvh
from tests.conftest import SHARED_DATA

BVH_FILES = sorted(SHARED_DATA.rglob("*.bvh")) if SHARED_DATA.is_dir() else []
SAMPLED_FRAMES = 60


def _sampled_copy(path: Path, tmp_path: Path, n: int) -> tuple[Path, np.ndarray]:
    """A BVH with the same hierarchy and ``n`` evenly spaced frames; returns it and the indices."""
    lines = path.read_text().splitlines()
    motion_at = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    frame_lines = [line for line in lines[motion_at + 3 :] if line.strip()]
    index = np.unique(np.linspace(0, len(frame_lines) - 1, n).round().astype(int))
    body = [*lines[: motion_at + 1], f"Frames: {len(index)}", lines[motion_at + 2]]
    body += [frame_lines[i] for i in index]
    copy = tmp_path / path.name
    copy.write_text("\n".join(body) + "\n")
    return copy, index


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_world_positions_match_bvhio(path: Path, tmp_path: Path, shared_data: Path) -> None:
    with warnings.catch_warnings():
        # PyGLM announces a future rename of its import; bvhio still uses "import glm".
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import bvhio

    motion = read_bvh(path)
    copy, index = _sampled_copy(path, tmp_path, SAMPLED_FRAMES)
    root = bvhio.readAsHierarchy(str(copy))
    layout = [joint for joint, _, _ in root.layout()]
    names = [joint.Name for joint in layout]
    assert set(names) == {j.name for j in motion.joints if not j.is_end_site}
    ours = motion.world_positions(names, frames=index)
    reference = np.empty_like(ours)
    for k in range(len(index)):
        root.loadPose(k)
        reference[k] = [list(joint.PositionWorld) for joint in layout]
    scale = float(np.abs(ours).max())
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-6 * scale)


def _scipy_world_positions(motion: BvhMotion) -> np.ndarray:
    """Independent float64 FK: scipy rotations, intrinsic order as listed, all joints."""
    n = motion.n_frames
    rotations: list[Rotation] = []
    positions = np.empty((n, len(motion.joints), 3))
    for i, joint in enumerate(motion.joints):
        columns = motion.motion[:, joint.first_column : joint.first_column + len(joint.channels)]
        translation = np.tile(np.asarray(joint.offset, dtype=float), (n, 1))
        order = ""
        angles = []
        for k, channel in enumerate(joint.channels):
            if channel in POSITION_CHANNELS:
                translation[:, "XYZ".index(channel[0])] = columns[:, k]
            else:
                order += channel[0]  # upper case: intrinsic rotations in scipy
                angles.append(columns[:, k])
        local = (
            Rotation.from_euler(order, np.stack(angles, axis=1), degrees=True)
            if order
            else Rotation.identity(n)
        )
        if joint.parent < 0:
            positions[:, i] = translation
            rotations.append(local)
        else:
            parent = rotations[joint.parent]
            positions[:, i] = positions[:, joint.parent] + parent.apply(translation)
            rotations.append(parent * local)
    return positions


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_world_positions_match_float64_scipy_reference(path: Path, shared_data: Path) -> None:
    motion = read_bvh(path)
    ours = motion.world_positions()
    np.testing.assert_allclose(ours, _scipy_world_positions(motion), rtol=0, atol=1e-6)
    end_sites = [j.name for j in motion.joints if j.is_end_site]
    assert end_sites and all(name.split(":")[-1].startswith("end_site") for name in end_sites)
