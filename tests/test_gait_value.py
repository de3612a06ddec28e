import numpy as np
import pytest

from service.core.gait import MAX_FRAMES, Gait, GaitValidationError


def _frames(t: int) -> np.ndarray:
    return np.zeros((t, 16, 3))


def test_a_valid_gait_is_stored_read_only_as_float64() -> None:
    gait = Gait(_frames(10).astype(np.float32), fps=30)
    assert gait.frames.dtype == np.float64
    assert gait.fps == 30.0
    assert gait.n_frames == 10
    with pytest.raises(ValueError):
        gait.frames[0, 0, 0] = 1.0


@pytest.mark.parametrize(
    ("frames", "fps", "message"),
    [
        (np.zeros((10, 15, 3)), 30, r"shape \(10, 15, 3\); expected \(frames, 16, 3\)"),
        (np.zeros((10, 16)), 30, r"shape \(10, 16\)"),
        (np.zeros((1, 16, 3)), 30, r"1 frame\(s\); expected at least 2"),
        (np.zeros((MAX_FRAMES + 1, 16, 3)), 30, rf"expected at most {MAX_FRAMES}"),
        (np.zeros((10, 16, 3)), 0, r"fps is 0.0; expected a finite number between"),
        (np.zeros((10, 16, 3)), float("nan"), r"fps is nan"),
        (np.zeros((10, 16, 3)), True, r"fps is True \(bool\)"),
        (np.zeros((10, 16, 3)), "30", r"fps is '30' \(str\)"),
        ([[["a", 0, 0]] * 16] * 3, 30, r"could not be read as an array of numbers"),
    ],
)
def test_invalid_gaits_are_refused_with_a_message_naming_the_problem(
    frames: object, fps: object, message: str
) -> None:
    with pytest.raises(GaitValidationError, match=message):
        Gait(frames, fps=fps)  # type: ignore[arg-type]


def test_a_non_finite_value_is_located() -> None:
    frames = _frames(5)
    frames[3, 6, 1] = np.inf
    with pytest.raises(GaitValidationError, match=r"frame 3, joint left_hand, axis y"):
        Gait(frames, fps=30)
