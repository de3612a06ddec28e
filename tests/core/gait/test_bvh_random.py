"""Property test: random hierarchies with any channel order agree with the scipy reference."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from service.core.gait.bvh import parse_bvh
from tests.core.gait.test_bvh_reference import _scipy_world_positions

ROTATIONS = ["Xrotation", "Yrotation", "Zrotation"]
POSITIONS = ["Xposition", "Yposition", "Zposition"]


@st.composite
def bvh_texts(draw: st.DrawFn) -> tuple[str, int]:
    n_joints = draw(st.integers(1, 7))
    parents = [-1] + [draw(st.integers(0, i - 1)) for i in range(1, n_joints)]
    channels = []
    for _ in range(n_joints):
        chosen = draw(st.lists(st.sampled_from(ROTATIONS + POSITIONS), unique=True, max_size=6))
        channels.append(chosen)
    end_site = [draw(st.booleans()) for _ in range(n_joints)]
    n_frames = draw(st.integers(0, 4))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-20, 20, size=(n_joints, 3))

    def block(i: int, depth: int) -> list[str]:
        pad = "\t" * depth
        keyword = "ROOT" if i == 0 else "JOINT"
        out = [f"{pad}{keyword} j{i}", pad + "{"]
        out.append(f"{pad}\tOFFSET {' '.join(repr(float(v)) for v in offsets[i])}")
        out.append(f"{pad}\tCHANNELS {len(channels[i])} {' '.join(channels[i])}".rstrip())
        for child in range(n_joints):
            if parents[child] == i:
                out += block(child, depth + 1)
        if end_site[i]:
            out += [f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET 0 1.5 -2", f"{pad}\t}}"]
        out.append(pad + "}")
        return out

    n_channels = sum(len(c) for c in channels)
    values = rng.uniform(-180, 180, size=(n_frames, n_channels))
    lines = ["HIERARCHY", *block(0, 0), "MOTION", f"Frames: {n_frames}", "Frame Time: .01"]
    lines += [" ".join(repr(float(v)) for v in row) for row in values]
    return "\r\n".join(lines) + "\r\n", n_frames


@settings(max_examples=60, deadline=None)
@given(bvh_texts())
def test_random_hierarchies_match_the_reference(case: tuple[str, int]) -> None:
    text, n_frames = case
    motion = parse_bvh(text)
    assert motion.n_frames == n_frames
    ours = motion.world_positions()
    if n_frames:
        np.testing.assert_allclose(ours, _scipy_world_positions(motion), rtol=0, atol=1e-9)
    else:
        assert ours.shape == (0, len(motion.joints), 3)
