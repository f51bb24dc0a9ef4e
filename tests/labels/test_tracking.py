"""The video cue (labels/tracking.py): a cargo drawn at known positions is found and followed to sub-pixel."""

import cv2
import numpy as np
import pytest

from magvla_data.jpeg import encode_jpeg
from magvla_data.labels.tracking import SCALE, track_cargo
from magvla_data.record.reader import FrameRecord

RADIUS_PX = 40  # full resolution


def _frames(centres_px: np.ndarray, shape: tuple[int, int] = (480, 640)) -> list[FrameRecord]:
    """Textured background, a bright disc with a dark core (the cargo) at each centre (x, y), full resolution."""
    rng = np.random.default_rng(0)
    background = cv2.GaussianBlur(rng.integers(60, 110, shape, dtype=np.uint8), (0, 0), 3)
    frames = []
    for k, (x, y) in enumerate(centres_px):
        grey = background.copy()
        cv2.circle(grey, (int(round(x * 16)), int(round(y * 16))), RADIUS_PX * 16, 220, -1, cv2.LINE_AA, shift=4)
        cv2.circle(grey, (int(round(x * 16)), int(round(y * 16))), RADIUS_PX * 8, 150, -1, cv2.LINE_AA, shift=4)
        jpeg = encode_jpeg(np.repeat(grey[..., None], 3, axis=2), 95)
        frames.append(FrameRecord(host_ns=k * 33_333_333, device_ns=k, seq=k, jpeg=jpeg))
    return frames


def test_a_moving_cargo_is_followed_to_sub_pixel_on_average() -> None:
    t = np.arange(40)
    centres = np.stack([200 + 2.6 * t, 240 + 1.3 * np.sin(t / 6.0) * 10], axis=1)  # up to 2.6 px a frame
    track = track_cargo(_frames(centres), (RADIUS_PX * 0.7, RADIUS_PX * 1.3))
    assert track is not None
    positions, scores = track
    moved = (positions - positions[0]) * SCALE  # half-resolution pixels -> full resolution
    error = np.abs(moved - (centres - centres[0]))
    assert error.max() < 0.5 and error.mean() < 0.2, error  # full-resolution px (5 µm each; move_um is 40)
    assert scores[0] == 1.0 and scores[1:].min() > 0.9  # the template matches the unchanged cargo


def test_no_cargo_or_one_at_the_border_gives_no_track() -> None:
    assert track_cargo(_frames(np.array([[-500.0, -500.0]] * 3)), (28.0, 52.0)) is None  # nothing in view
    assert track_cargo(_frames(np.array([[20.0, 240.0]] * 3)), (28.0, 52.0)) is None  # template off the frame


@pytest.mark.parametrize("speed_px", [60.0])
def test_a_jump_beyond_the_search_window_leaves_the_track_behind(speed_px: float) -> None:
    centres = np.array([[200.0 + speed_px * k, 240.0] for k in range(4)])
    track = track_cargo(_frames(centres), (RADIUS_PX * 0.7, RADIUS_PX * 1.3))
    assert track is not None
    positions, scores = track
    assert scores[1:].max() < 0.9  # what the labeller sees as a lost track (its max_step_um check)
    assert np.abs(positions[-1, 0] * SCALE - centres[-1, 0]) > 20
