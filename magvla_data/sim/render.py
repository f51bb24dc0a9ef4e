"""Top-down microscope renderer: 1280x960 RGB uint8 in a few milliseconds on one core.

The static part (bright-field illumination with vignetting, substrate texture, channel walls, the goal marking)
and the noise tiles are drawn once per phantom and appearance in a process (``_STATIC``: every episode of a task
shows the same phantom, and drawing them is most of a first frame's time); each frame copies the static part,
draws the cargo and the robot with OpenCV's anti-aliased primitives at sub-pixel precision, and adds sensor noise
taken at a random offset from a noise tile. The robot is a dark elongated body with a bright marker on its
magnetic north end, so its orientation (including polarity) is visible. Pixel = position_um / ``um_per_px``
(the phantom frame is the image frame).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from magvla_data.errors import ConfigError
from magvla_data.rig.interfaces import FRAME_HEIGHT_PX, FRAME_WIDTH_PX
from magvla_data.sim.phantom import Phantom

_SHIFT = 4  # OpenCV sub-pixel bits
_SUB = 1 << _SHIFT


@dataclass(frozen=True)
class RenderConfig:
    """Appearance of the microscope image.

    Args:
        um_per_px: Micrometres per pixel (5 um/px gives a 6.4 x 4.8 mm field of view).
        width_px: Image width in pixels.
        height_px: Image height in pixels.
        vignette: Relative brightness lost at the image corners (0 = flat illumination).
        noise_sigma: Standard deviation of the sensor noise in grey levels.
        seed: Seed of the static texture and the noise tile.
    """

    um_per_px: float = 5.0
    width_px: int = FRAME_WIDTH_PX
    height_px: int = FRAME_HEIGHT_PX
    vignette: float = 0.35
    noise_sigma: float = 2.5
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.um_per_px > 0:
            raise ConfigError(f"RenderConfig.um_per_px must be > 0, got {self.um_per_px!r}")
        if self.width_px < 16 or self.height_px < 16:
            raise ConfigError("RenderConfig.width_px and height_px must be >= 16")
        if not 0.0 <= self.vignette < 1.0:
            raise ConfigError(f"RenderConfig.vignette must be in [0, 1), got {self.vignette!r}")
        if self.noise_sigma < 0:
            raise ConfigError(f"RenderConfig.noise_sigma must be >= 0, got {self.noise_sigma!r}")


_STATIC: dict[tuple[object, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # Renderer._static_layers
_STATIC_KEPT = 6  # the three tasks, each with a second appearance (~12 MB a set)
_STATIC_LOCK = threading.Lock()  # renderers are built on the cameras' threads: one draws, the others wait for it

ROBOT_RGB = (52, 40, 34)
ROBOT_MARK_RGB = (220, 70, 50)
CARGO_FILL_RGB = (236, 224, 170)
CARGO_RIM_RGB = (120, 100, 40)


class Renderer:
    """Renders one phantom; call ``render(robot_xy, angle, cargo_xy)`` per frame."""

    def __init__(
        self,
        phantom: Phantom,
        config: RenderConfig,
        robot_length_um: float,
        robot_width_um: float,
        cargo_radius_um: float,
    ) -> None:
        self.config = config
        self.phantom = phantom
        self._robot_half_len_px = robot_length_um / 2.0 / config.um_per_px
        self._robot_half_wid_px = robot_width_um / 2.0 / config.um_per_px
        self._cargo_radius_px = cargo_radius_um / config.um_per_px
        self.background, self._noise_pos, self._noise_neg = self._static_layers()
        self._rng = np.random.default_rng(config.seed + 1)

    # -- static part -------------------------------------------------------------------------------------------
    def _static_layers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(background, positive noise tile, negative noise tile), read-only, shared by every renderer of the same
        phantom and appearance (they are a function of those alone: ``config.seed`` seeds them)."""
        key = (self.phantom.task, self.phantom.config, self.config)
        with _STATIC_LOCK:
            layers = _STATIC.get(key)
            if layers is None:
                rng = np.random.default_rng(self.config.seed)
                layers = (self._draw_background(rng), *self._noise_tiles(rng))
                for layer in layers:
                    layer.setflags(write=False)
                while len(_STATIC) >= _STATIC_KEPT:
                    _STATIC.pop(next(iter(_STATIC)))
                _STATIC[key] = layers
        return layers

    def _to_px(self, pts_um: np.ndarray) -> np.ndarray:
        return np.round(np.asarray(pts_um) / self.config.um_per_px * _SUB).astype(np.int32)

    def _draw_background(self, rng: np.random.Generator) -> np.ndarray:
        cfg = self.config
        h, w = cfg.height_px, cfg.width_px
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        cx, cy = w * 0.47, h * 0.53  # the lamp is never perfectly centred
        r2 = ((xx - cx) / (w / 2)) ** 2 + ((yy - cy) / (h / 2)) ** 2
        illum = 1.0 - cfg.vignette * np.clip(r2 / 2.0, 0, 1) ** 0.8  # (H, W)
        # low-frequency substrate texture: upsampled smooth noise
        coarse = rng.normal(0.0, 1.0, (h // 32 + 2, w // 32 + 2)).astype(np.float32)
        texture = cv2.resize(cv2.GaussianBlur(coarse, (0, 0), 1.2), (w, h), interpolation=cv2.INTER_CUBIC)
        base = np.array([196.0, 204.0, 208.0], dtype=np.float32)  # bright field, slightly cold
        img = (base[None, None, :] * illum[..., None] + 6.0 * texture[..., None]).clip(0, 255)
        img = img.astype(np.uint8)
        # channel lumen: slightly brighter, warmer fluid
        lumen = np.zeros((h, w), np.uint8)
        cv2.fillPoly(lumen, [self._to_px(self.phantom.lumen_polygon_um())], 255, cv2.LINE_AA, _SHIFT)
        lumen_f = cv2.GaussianBlur(lumen, (0, 0), 1.5).astype(np.float32)[..., None] / 255.0
        fluid = np.array([14.0, 10.0, 2.0], dtype=np.float32)
        img = (img.astype(np.float32) + lumen_f * fluid * illum[..., None]).clip(0, 255).astype(np.uint8)
        # goal region: faint printed marking
        goal = self._to_px(self.phantom.goal_polygon_um())
        overlay = img.copy()
        cv2.fillPoly(overlay, [goal], (150, 200, 150), cv2.LINE_AA, _SHIFT)
        img = cv2.addWeighted(overlay, 0.25, img, 0.75, 0.0)
        # walls: dark PDMS edges with a soft halo
        wall_px = max(2, int(round(self.phantom.config.wall_thickness_um / cfg.um_per_px)))
        walls = np.zeros((h, w), np.uint8)
        for line in self.phantom.walls_um:
            cv2.polylines(walls, [self._to_px(line)], False, 255, wall_px, cv2.LINE_AA, _SHIFT)
        walls_f = cv2.GaussianBlur(walls, (0, 0), 1.0).astype(np.float32)[..., None] / 255.0
        wall_rgb = np.array([70.0, 78.0, 86.0], dtype=np.float32)
        img = (img * (1 - walls_f) + wall_rgb * walls_f).astype(np.uint8)
        return np.ascontiguousarray(img)

    def _noise_tiles(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        shape = (cfg.height_px + 64, cfg.width_px + 64, 3)
        noise = rng.normal(0.0, cfg.noise_sigma, shape).round().clip(-127, 127)
        return np.maximum(noise, 0).astype(np.uint8), np.maximum(-noise, 0).astype(np.uint8)

    # -- per frame -------------------------------------------------------------------------------------------
    def render(self, robot_xy_um: np.ndarray, robot_angle_rad: float, cargo_xy_um: np.ndarray) -> np.ndarray:
        """One (H, W, 3) RGB uint8 frame."""
        img = self.background.copy()
        self.draw_cargo(img, cargo_xy_um)
        self.draw_robot(img, robot_xy_um, robot_angle_rad)
        if self.config.noise_sigma > 0:
            dy, dx = (int(v) for v in self._rng.integers(0, 64, size=2))
            h, w = self.config.height_px, self.config.width_px
            cv2.add(img, self._noise_pos[dy : dy + h, dx : dx + w], dst=img)
            cv2.subtract(img, self._noise_neg[dy : dy + h, dx : dx + w], dst=img)
        return img

    def draw_cargo(self, img: np.ndarray, cargo_xy_um: np.ndarray) -> None:
        c = tuple(int(v) for v in self._to_px(cargo_xy_um))
        r = round(self._cargo_radius_px * _SUB)
        cv2.circle(img, c, r, CARGO_FILL_RGB, -1, cv2.LINE_AA, _SHIFT)
        cv2.circle(img, c, r, CARGO_RIM_RGB, 2, cv2.LINE_AA, _SHIFT)

    def draw_robot(self, img: np.ndarray, robot_xy_um: np.ndarray, robot_angle_rad: float) -> None:
        cx, cy = np.asarray(robot_xy_um, dtype=float) / self.config.um_per_px
        axis = np.array([np.cos(robot_angle_rad), np.sin(robot_angle_rad)])
        normal = np.array([-axis[1], axis[0]])
        hl, hw = self._robot_half_len_px, self._robot_half_wid_px
        # capsule outline: a rectangle with two semicircular caps
        core = hl - hw
        angles = np.linspace(-np.pi / 2, np.pi / 2, 9)
        cap_front = [np.array([cx, cy]) + axis * (core + hw * np.cos(a)) + normal * hw * np.sin(a) for a in angles]
        cap_back = [np.array([cx, cy]) - axis * (core + hw * np.cos(a)) - normal * hw * np.sin(a) for a in angles]
        outline = np.round(np.array(cap_front + cap_back) * _SUB).astype(np.int32)
        cv2.fillPoly(img, [outline], ROBOT_RGB, cv2.LINE_AA, _SHIFT)
        mark = np.array([cx, cy]) + axis * (hl - 1.2 * hw)
        cv2.circle(
            img,
            tuple(int(v) for v in np.round(mark * _SUB)),
            round(0.55 * hw * _SUB),
            ROBOT_MARK_RGB,
            -1,
            cv2.LINE_AA,
            _SHIFT,
        )
