import numpy as np
import pytest

from magvla_data.sim.phantom import build_phantom
from magvla_data.sim.physics import WorldConfig
from magvla_data.sim.render import RenderConfig, Renderer


def _renderer(task: str = "B", **kw) -> Renderer:
    w = WorldConfig()
    return Renderer(build_phantom(task), RenderConfig(**kw), w.robot_length_um, w.robot_width_um, w.cargo_radius_um)


def _dark_centroid_px(img: np.ndarray, threshold: int = 90) -> np.ndarray:
    grey = img.mean(axis=2)
    ys, xs = np.nonzero(grey < threshold)
    return np.array([xs.mean(), ys.mean()])


def test_frame_is_1280x960_rgb_uint8() -> None:
    img = _renderer().render(np.array([1200.0, 3900.0]), 0.0, np.array([2000.0, 3900.0]))
    assert img.shape == (960, 1280, 3) and img.dtype == np.uint8


def test_robot_and_cargo_are_visible_at_their_true_positions() -> None:
    r = _renderer(noise_sigma=0.0)
    robot_um, cargo_um = np.array([1300.0, 3900.0]), np.array([2200.0, 3880.0])
    img = r.render(robot_um, 0.4, cargo_um)
    diff = np.abs(img.astype(int) - r.background.astype(int)).sum(axis=2)
    # the robot: dark pixels where the background is not dark
    robot_mask = (img.mean(axis=2) < 65) & (r.background.mean(axis=2) > 120)
    ys, xs = np.nonzero(robot_mask)
    np.testing.assert_allclose([xs.mean(), ys.mean()], robot_um / 5.0, atol=2.0)
    # the cargo: changed, bright yellowish pixels
    cargo_mask = (diff > 30) & (img[..., 2].astype(int) < img[..., 0].astype(int) - 30) & (img.mean(axis=2) > 150)
    ys, xs = np.nonzero(cargo_mask)
    np.testing.assert_allclose([xs.mean(), ys.mean()], cargo_um / 5.0, atol=2.0)
    assert cargo_mask.sum() > 0.7 * np.pi * (195 / 5.0) ** 2


@pytest.mark.parametrize("angle", [0.0, 1.0, 2.5])
def test_robot_orientation_is_visible(angle: float) -> None:
    r = _renderer(noise_sigma=0.0)
    centre = np.array([1300.0, 3900.0])
    img = r.render(centre, angle, np.array([4000.0, 1000.0]))
    red = (img[..., 0].astype(int) - img[..., 2].astype(int)) > 100
    ys, xs = np.nonzero(red)
    marker = np.array([xs.mean(), ys.mean()]) - centre / 5.0
    assert np.dot(marker / np.linalg.norm(marker), [np.cos(angle), np.sin(angle)]) > 0.99


def test_illumination_is_uneven_and_noise_varies_per_frame() -> None:
    r = _renderer()
    bg = r.background.mean(axis=2)
    assert bg[480, 600] - bg[10, 10] > 20  # vignetting
    a = r.render(np.array([1300.0, 3900.0]), 0.0, np.array([2200.0, 3880.0]))
    b = r.render(np.array([1300.0, 3900.0]), 0.0, np.array([2200.0, 3880.0]))
    noise = a.astype(int) - b.astype(int)
    assert 2.0 < noise.std() < 10.0
