"""The microscope frames' JPEG, in one place: how the recorders encode them and the dataset builder decodes them.

frame (H, W, 3) RGB ──► encode_jpeg (OpenCV, quality q) ──► the raw MCAP file ──► decode_jpeg ──► RGB
as_recorded(frame, q) = decode_jpeg(encode_jpeg(frame, q)): the pixels a recorded frame has after recording,
which closed-loop control gives the policy too (magvla_model/preprocess.py).
"""

from __future__ import annotations

import cv2
import numpy as np

from magvla_data.contract import RECORD_QUALITY
from magvla_data.errors import BadInput

__all__ = ["RECORD_QUALITY", "as_recorded", "decode_jpeg", "encode_jpeg"]
IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", cv2.IMREAD_COLOR)  # OpenCV >= 4.10 decodes straight to RGB


def encode_jpeg(image_rgb: np.ndarray, quality: int = RECORD_QUALITY) -> bytes:
    """JPEG bytes of an (H, W, 3) RGB uint8 frame."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray | None:
    """The (H, W, 3) RGB uint8 frame of JPEG bytes; None when they do not decode."""
    rgb = cv2.imdecode(np.frombuffer(data, np.uint8), IMREAD_RGB)
    if rgb is None:
        return None
    return rgb if IMREAD_RGB != cv2.IMREAD_COLOR else cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)


def jpeg_shape(data: bytes) -> tuple[int, int, int]:
    """(H, W, 3) of JPEG bytes from the header alone (no decoding); ValueError when there is no JPEG header."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            if image.format != "JPEG":
                raise BadInput(f"not a JPEG ({image.format})")
            width, height = image.size
    except UnidentifiedImageError:
        raise BadInput("not a JPEG (no image header)") from None
    return height, width, 3


def as_recorded(image_rgb: np.ndarray, quality: int = RECORD_QUALITY) -> np.ndarray:
    """The frame as a recording at ``quality`` keeps it: through the recorders' JPEG and back."""
    rgb = decode_jpeg(encode_jpeg(image_rgb, quality))
    assert rgb is not None  # our own encoder's output always decodes
    return rgb
