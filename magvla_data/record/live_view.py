"""Optional live view of a recording in Rerun (``magvla record --live``)."""

from __future__ import annotations

import cv2

from magvla_data.rig.interfaces import CameraFrame


class RerunLiveView:
    """Streams every ``every``-th microscope frame, JPEG-compressed at half size, to a Rerun viewer."""

    def __init__(self, spawn: bool = True, every: int = 3) -> None:
        import rerun as rr

        self._rr = rr
        rr.init("magvla-record", spawn=spawn)
        self._every = every
        self._count = 0

    def frame(self, frame: CameraFrame) -> None:
        self._count += 1
        if self._count % self._every:
            return
        rr = self._rr
        small = cv2.resize(frame.image, (frame.image.shape[1] // 2, frame.image.shape[0] // 2))
        rr.set_time("capture", timestamp=frame.host_ns * 1e-9)
        rr.log("microscope", rr.Image(small).compress(jpeg_quality=75))
