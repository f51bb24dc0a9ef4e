"""The microscope frame at another size, in one place: how a dataset build stores smaller frames
(``build-dataset --image-width/--image-height``) and how a simulated env observes them (``--env.image_width``), so
that a policy trained on such a dataset sees the same pixels in closed loop.

recorded frame (H, W, 3) ──► resize_frame (INTER_AREA: the mean of each output pixel's footprint) ──► (h, w, 3)
"""

from __future__ import annotations

import cv2
import numpy as np

MIN_SIDE_PX = 16  # a frame smaller than this shows no cargo


def frame_size_error(width_px: int | None, height_px: int | None) -> str | None:
    """Why (width, height) cannot be a stored frame size, or None when it can (both None: the recorded size).

    Both sides or neither (a size is never guessed from one side); each even (the videos' 4:2:0 chroma halves
    both) and at least ``MIN_SIDE_PX``.
    """
    if (width_px is None) != (height_px is None):
        return "needs both the width and the height (or neither: the recorded size)"
    for name, side in (("width", width_px), ("height", height_px)):
        if side is not None and (side < MIN_SIDE_PX or side % 2):
            return f"{name} must be an even number of pixels >= {MIN_SIDE_PX}, got {side}"
    return None


def resize_frame(frame_rgb: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (height_px, width_px, 3) uint8 with INTER_AREA (the frame itself when it has that size)."""
    if frame_rgb.shape[:2] == (height_px, width_px):
        return frame_rgb
    return cv2.resize(frame_rgb, (width_px, height_px), interpolation=cv2.INTER_AREA)
