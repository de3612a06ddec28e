"""The stimulus player in Chromium: front-view projection against a numpy reference, and
playback paced by elapsed time (Playwright's fake clock drives requestAnimationFrame)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.core.gait.gait import JOINT_INDEX
from service.web.templating import STATIC_DIR
from tests.browser.conftest import install_paused_clock

pytestmark = pytest.mark.browser

PLAYER_JS = Path(STATIC_DIR) / "js" / "player.js"

# A standing figure facing +z (its left is +x), metres, y up: joint -> (x, y, z).
_POSE = {
    "root": (0.0, 1.0, 0.0),
    "spine": (0.0, 1.25, 0.0),
    "neck": (0.0, 1.5, 0.0),
    "head": (0.0, 1.68, 0.02),
    "left_shoulder": (0.2, 1.45, 0.0),
    "left_elbow": (0.25, 1.2, 0.0),
    "left_hand": (0.27, 0.95, 0.05),
    "right_shoulder": (-0.2, 1.45, 0.0),
    "right_elbow": (-0.25, 1.2, 0.0),
    "right_hand": (-0.27, 0.95, -0.05),
    "left_hip": (0.1, 0.95, 0.0),
    "left_knee": (0.11, 0.5, 0.03),
    "left_foot": (0.12, 0.05, 0.0),
    "right_hip": (-0.1, 0.95, 0.0),
    "right_knee": (-0.11, 0.5, -0.03),
    "right_foot": (-0.12, 0.05, 0.0),
}


def _walk(heading_rad: float, speed: float, n_frames: int = 60, fps: float = 30.0) -> np.ndarray:
    """The figure walking along ``heading`` (angle from +z towards +x) with a lateral sway."""
    pose = np.array([_POSE[name] for name in sorted(_POSE, key=JOINT_INDEX.__getitem__)])
    t = np.arange(n_frames) / fps
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    # Rotation about y taking +z to (s, 0, c): x' = c x + s z, z' = -s x + c z.
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    frames = np.empty((n_frames, 16, 3))
    for k in range(n_frames):
        local = pose.copy()
        # One sway cycle over the clip, so the root ends exactly on the heading line.
        local[:, 0] += 0.03 * np.sin(2 * np.pi * t[k] / t[-1])
        local[:, 2] += speed * t[k]
        frames[k] = local @ rot.T + np.array([1.5, 0.0, -2.0])
    return frames


def _reference_front(frames: np.ndarray, heading_rad: float) -> np.ndarray:
    forward = np.array([np.sin(heading_rad), 0.0, np.cos(heading_rad)])
    left = np.cross([0.0, 1.0, 0.0], forward)
    lateral = frames @ left
    lateral -= (frames[:, JOINT_INDEX["root"]] @ left).mean()
    return np.stack([lateral, frames[..., 1]], axis=-1)


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 640, "height": 480})
    page = context.new_page()
    page.set_content('<canvas id="c" width="320" height="240" style="width:320px"></canvas>')
    page.add_script_tag(content=PLAYER_JS.read_text())
    try:
        yield page
    finally:
        context.close()


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, -135.0, 37.0])
def test_front_projection_matches_numpy_reference(page: Any, heading_deg: float) -> None:
    heading = np.deg2rad(heading_deg)
    frames = _walk(heading, speed=1.3)
    result = page.evaluate("f => DemeanorPlayer.projectFront(f)", frames.tolist())
    np.testing.assert_allclose(result["forward"], [np.sin(heading), np.cos(heading)], atol=1e-9)
    np.testing.assert_allclose(
        np.array(result["points"]), _reference_front(frames, heading), atol=1e-9
    )


def test_walker_left_hand_is_on_the_viewers_right(page: Any) -> None:
    points = np.array(
        page.evaluate("f => DemeanorPlayer.projectFront(f).points", _walk(0.7, 1.0).tolist())
    )
    assert (points[:, JOINT_INDEX["left_hand"], 0] > points[:, JOINT_INDEX["right_hand"], 0]).all()


def test_walking_in_place_takes_the_heading_from_the_pelvis(page: Any) -> None:
    heading = np.deg2rad(-60.0)
    frames = _walk(heading, speed=0.0)
    forward = page.evaluate("f => DemeanorPlayer.heading(f)", frames.tolist())
    np.testing.assert_allclose(forward, [np.sin(heading), np.cos(heading)], atol=1e-9)


@pytest.mark.parametrize(
    ("elapsed", "fps", "expected"),
    [(0.0, 30.0, 0), (0.0333, 30.0, 0), (0.034, 30.0, 1), (1.0, 120.0, 120), (2.49, 24.0, 59)],
)
def test_frame_is_floor_of_elapsed_times_fps(
    page: Any, elapsed: float, fps: float, expected: int
) -> None:
    assert page.evaluate("([e, f]) => DemeanorPlayer.frameAt(e, f)", [elapsed, fps]) == expected


def _start_player(page: Any, frames: np.ndarray, fps: float) -> None:
    page.evaluate(
        """([joints, fps]) => {
            window.viewed = 0;
            const done = () => { window.viewed += 1; };
            window.player = new DemeanorPlayer.Player(document.getElementById("c"),
                {fps: fps, joints: joints}, {onFirstViewingComplete: done});
            window.player.play();
        }""",
        [frames.tolist(), fps],
    )


def test_one_viewing_lasts_the_clip_whatever_the_refresh_rate(page: Any) -> None:
    install_paused_clock(page)
    page.reload()
    page.set_content('<canvas id="c" width="320" height="240"></canvas>')
    page.add_script_tag(content=PLAYER_JS.read_text())
    # 45 frames at 30 fps: 1.5 s of capture time, whatever the screen does.
    _start_player(page, _walk(0.0, 1.2, n_frames=45), fps=30.0)
    page.clock.run_for(1400)
    assert page.evaluate("window.viewed") == 0
    assert page.evaluate("window.player.playing") is True
    page.clock.run_for(200)
    assert page.evaluate("window.viewed") == 1
    assert page.evaluate("window.player.playing") is False
    watched = page.evaluate("window.player.watchedMs()")
    assert watched == 1500
    # At 30 fps against a ~60 Hz refresh no capture frame is skipped.
    assert page.evaluate("window.player.droppedFrames()") == 0


def test_frames_the_screen_cannot_show_count_as_dropped(page: Any) -> None:
    install_paused_clock(page)
    page.reload()
    page.set_content('<canvas id="c" width="320" height="240"></canvas>')
    page.add_script_tag(content=PLAYER_JS.read_text())
    # 120 fps capture on a ~60 Hz refresh (the fake clock's frames are 16 ms apart): about
    # every other frame cannot be drawn; the clip still takes its 1 s of capture time.
    _start_player(page, _walk(0.0, 1.2, n_frames=120), fps=120.0)
    page.clock.run_for(1100)
    assert page.evaluate("window.viewed") == 1
    dropped = page.evaluate("window.player.droppedFrames()")
    drawn = 120 - dropped
    # 1 s / 16 ms per refresh = 62.5 refreshes, so 62 or 63 distinct frames are drawn.
    assert 61 <= drawn <= 64, dropped
