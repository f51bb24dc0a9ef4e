"""The video cue of the phase labeller: find the cargo in the first frame, then track it through the episode.

    first frame ──► Hough circle of the cargo's radius ──► template around it
    every frame ──► normalised template matching in a window around the position the last motion predicts
                ──► best match less a motion prior (``MOTION_PRIOR``) ──► sub-pixel peak

The motion prior keeps the track on the cargo when the microrobot, a disc much like it, comes alongside: without
it the match can walk from the cargo to the robot along the search window's edge (docs/labels.md).

Works on half-resolution grey frames (``SCALE`` = 2: the JPEG decoder reduces while decoding).
"""

from __future__ import annotations

import cv2
import numpy as np

from magvla_data.contract import CAMERA_FPS
from magvla_data.errors import BadInput
from magvla_data.record.reader import FrameRecord

SCALE = 2  # track on half-resolution grey frames (JPEG can decode straight to that)
SEARCH_PX = 12  # the cargo moves < 12 half-pixels (120 um) a frame period
# match score given up per squared half-pixel between a candidate and the predicted position, per frame period: at
# the window's edge 0.29, so a match that far must beat the one where the cargo is expected by that much
MOTION_PRIOR = 0.002
FRAME_PERIOD_NS = 1e9 / CAMERA_FPS


def _grey(frame: FrameRecord) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_2)
    if img is None:
        raise BadInput(f"frame {frame.seq}: not a decodable JPEG")
    return img


def _find_cargo(grey: np.ndarray, radius_px: tuple[float, float]) -> tuple[np.ndarray, float] | None:
    blurred = cv2.GaussianBlur(grey, (0, 0), 1.5)
    circles = cv2.HoughCircles(
        blurred,
        cv2.HOUGH_GRADIENT,
        dp=1.0,
        minDist=radius_px[0] * 2,
        param1=80,
        param2=25,
        minRadius=int(radius_px[0]),
        maxRadius=int(np.ceil(radius_px[1])),
    )
    if circles is None:
        return None
    x, y, r = circles[0][0]
    return np.array([x, y], dtype=float), float(r)


def _subpixel(scores: np.ndarray, loc: tuple[int, int]) -> np.ndarray:
    x, y = loc
    offset = np.zeros(2)
    for axis, (i, j) in enumerate(((x, y), (y, x))):
        line = scores[j, :] if axis == 0 else scores[:, j]
        if 0 < i < len(line) - 1:
            a, b, c = line[i - 1], line[i], line[i + 1]
            denom = a - 2 * b + c
            if abs(denom) > 1e-9:
                offset[axis] = 0.5 * (a - c) / denom
    return np.array([x, y], dtype=float) + offset


def track_cargo(frames: list[FrameRecord], radius_px: tuple[float, float]) -> tuple[np.ndarray, np.ndarray] | None:
    """Cargo centre per frame (N, 2) in half-resolution pixels and the match score (N,), or None if not found."""
    first = _grey(frames[0])
    found = _find_cargo(first, (radius_px[0] / SCALE, radius_px[1] / SCALE))
    if found is None:
        return None
    centre, r = found
    half = int(np.ceil(r * 1.3))
    h, w = first.shape
    x0, y0 = int(round(centre[0])), int(round(centre[1]))
    if x0 - half < 0 or y0 - half < 0 or x0 + half >= w or y0 + half >= h:
        return None
    template = first[y0 - half : y0 + half + 1, x0 - half : x0 + half + 1]
    cut_offset = centre - np.array([x0, y0])  # the template is cut at whole pixels; positions stay the circle's
    positions = np.zeros((len(frames), 2))
    scores = np.zeros(len(frames))
    positions[0], scores[0] = centre, 1.0
    pos, velocity = centre.copy(), np.zeros(2)  # velocity: half-pixels a frame period
    for i in range(1, len(frames)):
        grey = _grey(frames[i])
        periods = max(1.0, (frames[i].host_ns - frames[i - 1].host_ns) / FRAME_PERIOD_NS)  # > 1 after a gap
        predicted = pos + velocity * periods
        search = half + int(np.ceil(SEARCH_PX * periods))
        cx, cy = int(round(predicted[0])), int(round(predicted[1]))
        xa, ya = max(cx - search, 0), max(cy - search, 0)
        xb, yb = min(cx + search + 1, w), min(cy + search + 1, h)
        window = grey[ya:yb, xa:xb]
        if window.shape[0] <= template.shape[0] or window.shape[1] <= template.shape[1]:
            positions[i:], scores[i:] = pos, 0.0
            break
        result = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
        origin = np.array([xa + half, ya + half]) + cut_offset  # a result index -> a cargo centre
        ys, xs = np.indices(result.shape)
        px, py = predicted - origin
        prior = result - MOTION_PRIOR / periods**2 * ((xs - px) ** 2 + (ys - py) ** 2)
        _, _, _, loc = cv2.minMaxLoc(prior.astype(np.float32))
        new = _subpixel(prior, (int(loc[0]), int(loc[1]))) + origin
        velocity = 0.5 * velocity + 0.5 * (new - pos) / periods
        pos = new
        positions[i], scores[i] = pos, float(result[loc[1], loc[0]])
    return positions, scores
