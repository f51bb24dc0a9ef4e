"""The one path from a microscope frame to the policy's input, for training and for control.

    training (magvla_model/data.py):
        recorded JPEG ──► dataset video (AV1) ──► decoded RGB ──► to_model_input ──► (S, S, 3) ──► backbone
    control (magvla_model/runtime.py, sim and rig alike):
        camera / simulator RGB ──► as_recorded (the recorders' JPEG at the sessions' quality) ──► to_model_input
          ──► (S, S, 3) ──► backbone

``to_model_input`` is the only resize: INTER_AREA to the backbone's ``image_size`` (every backbone gets S x S
frames, in training and in control, and its processor only normalises them). A frame at control time goes through
the JPEG a recorded frame went through. The dataset codec's round trip on top is not repeated at control time:
the dataset's AV1 encoder holds back seconds of frames before its first output and costs CPU on every frame;
what it leaves between the control input and the training input of the same frame is measured instead
(``benchmarks/preprocess_parity.py``, docs/benchmarks.md "Control-time pixels against training pixels").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from magvla_data.errors import ConfigError
from magvla_data.jpeg import RECORD_QUALITY, as_recorded


def to_model_input(frame_rgb: np.ndarray, image_size: int) -> np.ndarray:
    """One (H, W, 3) uint8 RGB frame resized to (image_size, image_size, 3) with INTER_AREA (as it is if so)."""
    if frame_rgb.shape[:2] == (image_size, image_size):
        return frame_rgb
    return cv2.resize(frame_rgb, (image_size, image_size), interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class ObservationConfig:
    """What a frame at control time goes through before the policy sees it.

    Args:
        image_size: S, the backbone's input side (``BackboneConfig.image_size``), px.
        jpeg_quality: The JPEG quality the training sessions were recorded with (``magvla record --jpeg-quality``,
            85 by default); None feeds the camera's frames uncompressed.
    """

    image_size: int
    jpeg_quality: int | None = RECORD_QUALITY

    def __post_init__(self) -> None:
        if self.image_size < 1:
            raise ConfigError(f"ObservationConfig.image_size must be >= 1 px, got {self.image_size}")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--jpeg-quality must be in 1..100, got {self.jpeg_quality}")

    def __call__(self, frame_rgb: np.ndarray) -> np.ndarray:
        """The model input (S, S, 3) uint8 of a camera frame (H, W, 3) uint8 RGB."""
        recorded = frame_rgb if self.jpeg_quality is None else as_recorded(frame_rgb, self.jpeg_quality)
        return to_model_input(recorded, self.image_size)
