"""Optional live view of a recording in Rerun (``magvla record --live``)."""

from __future__ import annotations

from pathlib import Path

import cv2

from magvla_data.rig.interfaces import CameraFrame


class RerunLiveView:
    """Streams every ``every``-th microscope frame, JPEG-compressed at half size, to a Rerun viewer.

    Args:
        spawn: Open a viewer (the live view); ``save`` writes to an .rrd file instead (headless).
        every: Show one frame in ``every`` (the viewer does not need 30 Hz).
        save: Path of an .rrd file to write instead of spawning a viewer.
    """

    def __init__(self, spawn: bool = True, every: int = 3, save: Path | None = None) -> None:
        import rerun as rr

        self._rr = rr
        self._rec = rr.RecordingStream("magvla-record")
        if save is not None:
            self._rec.save(str(save))
        elif spawn:
            self._rec.spawn()
        self._every = every
        self._count = 0
        self.logged = 0

    def frame(self, frame: CameraFrame) -> None:
        self._count += 1
        if self._count % self._every:
            return
        rr = self._rr
        small = cv2.resize(frame.image, (frame.image.shape[1] // 2, frame.image.shape[0] // 2))
        self._rec.set_time("capture", timestamp=frame.host_ns * 1e-9)
        self._rec.log("microscope", rr.Image(small).compress(jpeg_quality=75))
        self.logged += 1

    def close(self) -> None:
        """Flush and end the stream (an .rrd file is complete only then)."""
        self._rec.flush()
        self._rec.disconnect()
