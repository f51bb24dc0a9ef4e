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
