"""The one camera thread of every wall-clock loop (rig/camera_thread.py): frames handed on and kept as the newest;
what stopped it raised in the loop's thread."""

import threading
import time

import numpy as np
import pytest

from magvla_data.rig.camera_thread import CameraThread
from magvla_data.rig.interfaces import CameraFrame, DeviceLostError


class Camera:
    """Frames every 5 ms; ``lose_after`` frames, then DeviceLostError."""

    name = "microscope"
    fps = 200.0

    def __init__(self, lose_after: int | None = None) -> None:
        self.lose_after, self.seq = lose_after, 0

    def read(self) -> CameraFrame:
        time.sleep(0.005)
        if self.lose_after is not None and self.seq >= self.lose_after:
            raise DeviceLostError("camera 'microscope' lost: no frame for 2.0 s")
        self.seq += 1
        return CameraFrame(time.monotonic_ns(), self.seq, np.zeros((4, 4, 3), np.uint8))


def test_every_frame_goes_to_on_frame_in_order_and_the_newest_is_kept() -> None:
    seen: list[int] = []
    with CameraThread(Camera(), on_frame=lambda f: seen.append(f.seq)) as camera:
        first = camera.latest(timeout_s=5.0)
        deadline = time.monotonic() + 5.0
        while camera.frames < 10 and time.monotonic() < deadline:
            time.sleep(0.005)
        newest = camera.latest()
    assert first.seq >= 1 and newest.seq >= 10
    assert seen == list(range(1, len(seen) + 1)) and newest.seq in seen  # none skipped, none twice
    count = len(seen)
    time.sleep(0.05)
    assert len(seen) == count  # closed: the thread reads no more


def test_a_lost_camera_is_raised_in_the_loops_thread() -> None:
    camera = CameraThread(Camera(lose_after=3)).start()
    try:
        deadline = time.monotonic() + 5.0
        with pytest.raises(DeviceLostError, match="lost"):
            while time.monotonic() < deadline:
                camera.check()
                time.sleep(0.005)
        with pytest.raises(DeviceLostError):
            camera.latest()
    finally:
        camera.close()


def test_a_failing_sink_is_raised_not_swallowed() -> None:
    """A full disk in the recorder's sink stops the thread and reaches the loop, which ends the episode."""

    def full(_frame: CameraFrame) -> None:
        raise OSError(28, "No space left on device")

    with CameraThread(Camera(), on_frame=full) as camera:
        with pytest.raises(OSError, match="No space"):
            camera.latest(timeout_s=5.0)
        with pytest.raises(OSError):
            camera.check()


def test_no_frame_in_time_is_a_lost_camera() -> None:
    class Silent(Camera):
        def read(self) -> CameraFrame:
            threading.Event().wait(0.5)
            return super().read()

    with CameraThread(Silent()) as camera, pytest.raises(DeviceLostError, match="no frame in 0.05 s"):
        camera.latest(timeout_s=0.05)


class DueCamera(Camera):
    """A camera on a simulated clock: a frame is due every 5 ms of ``clock`` (ns)."""

    def __init__(self, clock: list[int]) -> None:
        super().__init__()
        self.clock, self.next_ns = clock, 0

    def due(self) -> bool:
        return self.clock[0] >= self.next_ns

    def read(self) -> CameraFrame:
        self.next_ns += 5_000_000
        self.seq += 1
        return CameraFrame(self.clock[0], self.seq, np.zeros((4, 4, 3), np.uint8))


def test_stepped_it_reads_in_the_loops_thread_exactly_the_frames_that_are_due() -> None:
    clock, seen = [0], []
    before = threading.active_count()
    with CameraThread(
        DueCamera(clock), on_frame=lambda f: seen.append((f.seq, threading.get_ident())), stepped=True
    ) as camera:  # noqa: E501
        assert threading.active_count() == before  # no thread
        assert camera.latest().seq == 1  # the frame due at 0
        clock[0] = 12_000_000  # 12 ms later: the frames of 5 and 10 ms
        camera.check()
        assert camera.latest().seq == 3 and camera.frames == 3
    assert seen == [(1, threading.get_ident()), (2, threading.get_ident()), (3, threading.get_ident())]
    with pytest.raises(TypeError, match="no due"):
        CameraThread(Camera(), stepped=True)
