"""A fake ``cv2.VideoCapture`` at the OpenCV boundary: paced frames with CLOCK_MONOTONIC timestamps."""

from __future__ import annotations

import time

import cv2
import numpy as np

BUFFERS = 4  # the frames a V4L2 driver holds for a reader that is late (OpenCV's default buffer count)


class FakeCapture:
    instances: list[FakeCapture] = []
    modes = {(1280, 960)}

    def __init__(self, source, api=None) -> None:
        self.source, self.api = source, api
        self.props: dict[int, float] = {
            cv2.CAP_PROP_FRAME_WIDTH: 640,
            cv2.CAP_PROP_FRAME_HEIGHT: 480,
            cv2.CAP_PROP_FPS: 30,
        }
        self.opened = source in (0, "/dev/video0")
        self.unplugged = False
        self.stall_until = 0.0
        self.count = 0
        self.next_t = time.monotonic()
        self.stamp_ms = 0.0
        FakeCapture.instances.append(self)

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self.opened

    def set(self, prop: int, value: float) -> bool:
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT):
            w = value if prop == cv2.CAP_PROP_FRAME_WIDTH else self.props[cv2.CAP_PROP_FRAME_WIDTH]
            h = value if prop == cv2.CAP_PROP_FRAME_HEIGHT else self.props[cv2.CAP_PROP_FRAME_HEIGHT]
            if prop == cv2.CAP_PROP_FRAME_HEIGHT and (w, h) not in self.modes:
                return False
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.stamp_ms
        return self.props.get(prop, 0.0)

    def read(self):
        if self.unplugged:
            time.sleep(0.01)
            return False, None
        period = 1.0 / self.props[cv2.CAP_PROP_FPS]
        # a reader that fell behind gets the frames the driver's buffers held, then the live ones: no backlog of its
        # own beyond BUFFERS (a starved reader used to get every frame it missed, in a burst)
        self.next_t = max(self.next_t + period, self.stall_until, time.monotonic() - BUFFERS * period)
        delay = self.next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self.stamp_ms = self.next_t * 1e3  # the driver stamps a frame when it is captured, not when it is read
        self.count += 1
        h, w = int(self.props[cv2.CAP_PROP_FRAME_HEIGHT]), int(self.props[cv2.CAP_PROP_FRAME_WIDTH])
        frame = np.full((h, w, 3), self.count % 255, np.uint8)
        return True, frame

    def release(self) -> None:
        self.opened = False
