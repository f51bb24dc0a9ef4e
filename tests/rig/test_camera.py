import time

import pytest

from magvla_data.rig.config import CameraConfig
from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.rig.opencv_camera import OpenCVCamera


def test_frames_are_rgb_1280x960_with_driver_timestamps(fake_camera) -> None:
    cam = OpenCVCamera(CameraConfig(source=0))
    capture = fake_camera.instances[-1]
    import cv2

    assert capture.api == cv2.CAP_V4L2
    assert capture.props[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter.fourcc(*"MJPG")
    frames = [cam.read() for _ in range(5)]
    assert frames[0].image.shape == (960, 1280, 3)
    assert [f.seq for f in frames] == [1, 2, 3, 4, 5]
    stamps = [f.device_time_s for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert abs(frames[-1].device_time_s - frames[-1].host_ns / 1e9) < 0.05  # same clock: CLOCK_MONOTONIC
    cam.close()


def test_a_reader_late_within_the_drivers_buffers_drops_nothing_and_beyond_them_counts_the_lost(fake_camera) -> None:
    # the driver stamps each frame when it is captured: a reader that a loaded machine schedules a few frames late
    # gets the buffered frames with their own times (no drop), one later than the buffers hold loses the overwritten
    from tests.mocks.fake_cv2_capture import BUFFERS

    cam = OpenCVCamera(CameraConfig(source=0))
    cam.read()
    time.sleep((BUFFERS - 1.5) / 30)
    stamps = [cam.read().device_time_s for _ in range(BUFFERS)]
    assert cam.dropped_frames == 0 and all(abs(b - a - 1 / 30) < 1e-6 for a, b in zip(stamps, stamps[1:], strict=False))
    time.sleep((BUFFERS + 6) / 30)
    cam.read()
    assert cam.dropped_frames >= 5
    cam.close()


def test_device_path_and_unavailable_mode(fake_camera) -> None:
    OpenCVCamera(CameraConfig(source="/dev/video0")).close()
    with pytest.raises(DeviceLostError, match="could not be opened"):
        OpenCVCamera(CameraConfig(source=3))
    with pytest.raises(DeviceLostError, match="not 1920x1080"):
        OpenCVCamera(CameraConfig(source=0, width=1920, height=1080))


def test_unplugged_camera_is_lost(fake_camera) -> None:
    cam = OpenCVCamera(CameraConfig(source=0), lost_after_s=0.1)
    cam.read()
    fake_camera.instances[-1].unplugged = True
    start = time.monotonic()
    with pytest.raises(DeviceLostError, match="no frame"):
        cam.read()
    assert time.monotonic() - start < 1.0


def _video(path, frame_ticks: list[int], size: tuple[int, int] = (1280, 960), fps: int = 30) -> None:
    """A generated video whose frames sit at frame_ticks / fps seconds (a gap = frames the camera dropped)."""
    import fractions

    import av
    import numpy as np

    with av.open(str(path), "w") as out:
        stream = out.add_stream("mpeg4", rate=fps)
        stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
        stream.codec_context.time_base = fractions.Fraction(1, fps)
        for i, tick in enumerate(frame_ticks):
            image = np.zeros((size[1], size[0], 3), np.uint8)
            image[:, :, 0] = (40 * i) % 256  # red ramps frame by frame
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts, frame.time_base = tick, fractions.Fraction(1, fps)
            out.mux(stream.encode(frame))
        out.mux(stream.encode())


def test_a_real_videocapture_source_through_the_same_driver(tmp_path) -> None:
    """The real cv2.VideoCapture (FFmpeg backend) on a generated video: mode check, timestamps, drops, RGB."""
    path = tmp_path / "microscope.mkv"
    _video(path, [0, 1, 2, 3, 6, 7, 8, 12])  # 2 frames missing after 3, 3 after 8
    cam = OpenCVCamera(CameraConfig(source=str(path), backend="ffmpeg"))
    frames = [cam.read() for _ in range(8)]
    assert frames[1].image.shape == (960, 1280, 3) and [f.seq for f in frames] == list(range(1, 9))
    assert frames[2].image[..., 0].mean() > frames[2].image[..., 2].mean() + 40  # RGB order, not BGR
    stamps = [f.device_time_s for f in frames[1:]]  # ms from the backend -> s
    assert stamps == pytest.approx([t / 30 for t in (1, 2, 3, 6, 7, 8, 12)], abs=2e-3)
    assert cam.dropped_frames == 2 + 3
    cam.close()
    with pytest.raises(DeviceLostError, match="gives 1280x960, not 640x480"):
        OpenCVCamera(CameraConfig(source=str(path), backend="ffmpeg", width=640, height=480))
    with pytest.raises(DeviceLostError, match="could not be opened"):
        OpenCVCamera(CameraConfig(source=str(tmp_path / "none.mkv"), backend="ffmpeg"))
