"""The build's AV1 encoder leaves the process on ordinary scheduling (SVT-AV1 as root makes its threads and the
thread that opens it SCHED_FIFO 99, and every process started afterwards inherits it)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from magvla_data.scheduling import demote, ordinary_scheduling, realtime_threads

LINUX = sys.platform.startswith("linux")
may_raise = pytest.mark.skipif(not LINUX or os.geteuid() != 0, reason="only root (as in CI) may raise a thread")


def _child_policy() -> str:
    """The scheduling policy a process started now gets, as ``chrt`` prints it."""
    return subprocess.run(
        [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"], capture_output=True, text=True, check=True
    ).stdout.strip()


@may_raise
def test_an_av1_encode_as_root_leaves_no_thread_real_time_and_children_ordinary(tmp_path: Path) -> None:
    from lerobot.configs.video import RGBEncoderConfig

    from magvla_data.dataset.encoder import encode_episode

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(12)]
    seen: list[list[int]] = []

    def during() -> object:  # what the codec's threads are while it encodes (after its first frame)
        for k, frame in enumerate(frames):
            if k == 3:
                seen.append(realtime_threads())
            yield frame

    count, _ = encode_episode(during(), tmp_path / "e.mp4", 10, RGBEncoderConfig(vcodec="libsvtav1", g=2), None)
    assert count == 12 and (tmp_path / "e.mp4").stat().st_size > 0
    assert seen == [[]]  # the codec's threads, put back as soon as it opened
    assert realtime_threads() == [] and os.sched_getscheduler(0) == os.SCHED_OTHER
    assert _child_policy() == str(os.SCHED_OTHER)


@may_raise
def test_the_guard_puts_back_only_the_threads_raised_inside_it() -> None:
    fifo = os.sched_param(10)
    kept = threading.Event()
    done = threading.Event()
    tids: list[int] = []

    def raised_before() -> None:
        tids.append(threading.get_native_id())
        os.sched_setscheduler(0, os.SCHED_FIFO, fifo)
        kept.set()
        done.wait(10)

    t = threading.Thread(target=raised_before)
    t.start()
    kept.wait(10)
    try:
        with ordinary_scheduling() as guard:
            os.sched_setscheduler(0, os.SCHED_RR, fifo)  # this thread, raised inside
            assert os.getpid() in realtime_threads()
            assert guard.restore() == 1
            assert os.sched_getscheduler(0) == os.SCHED_OTHER
            os.sched_setscheduler(0, os.SCHED_FIFO, fifo)
        assert os.sched_getscheduler(0) == os.SCHED_OTHER  # put back at exit too
        assert realtime_threads() == tids  # the thread raised before the guard is left as it was
    finally:
        demote(tids)
        done.set()
        t.join()


@may_raise
def test_a_thread_of_another_process_is_never_changed() -> None:
    other = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import os, time; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5)); time.sleep(30)",
        ]
    )
    try:
        for _ in range(200):
            if os.sched_getscheduler(other.pid) == os.SCHED_FIFO:
                break
            threading.Event().wait(0.02)
        assert demote([other.pid, 2**22 + 1]) == 0  # another process's thread, and no such thread
        assert os.sched_getscheduler(other.pid) == os.SCHED_FIFO
    finally:
        other.kill()
        other.wait()


@may_raise
def test_lerobots_encoder_opened_after_the_robot_connected_is_put_back_at_its_next_observation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """lerobot-record as root encodes while magvla's robot records (streaming encoding): LeRobot's own encoder, the
    real SVT-AV1, raises its threads; the robot's next observation after a second puts them back."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.video_utils import StreamingVideoEncoder
    from lerobot_robot_magvla.config_magvla import MagvlaSimConfig
    from lerobot_robot_magvla.robots import MagvlaSim

    import magvla_data.scheduling as scheduling

    clock = [0.0]
    monkeypatch.setattr(scheduling.time, "monotonic", lambda: clock[0])
    robot = MagvlaSim(MagvlaSimConfig(task="A", seed=0))
    robot.connect()
    encoder = StreamingVideoEncoder(fps=10, rgb_encoder=RGBEncoderConfig(vcodec="libsvtav1", g=2))
    try:
        encoder.start_episode(["observation.images.microscope"], tmp_path)
        rgb = np.zeros((96, 128, 3), np.uint8)
        for _ in range(4):
            encoder.feed_frame("observation.images.microscope", rgb)
        for _ in range(400):  # LeRobot's encoder thread opens the codec at its first frame
            if realtime_threads():
                break
            threading.Event().wait(0.05)
        assert realtime_threads(), "SVT-AV1 as root raised no thread: nothing for the robot to put back"
        robot.get_observation()
        assert realtime_threads(), "put back before a second passed"
        clock[0] += 1.5
        robot.get_observation()
        assert realtime_threads() == []
        encoder.finish_episode()
    finally:
        encoder.close()
        robot.disconnect()
        demote(realtime_threads())


@may_raise
def test_the_video_writer_with_svt_av1_leaves_no_thread_real_time(tmp_path: Path) -> None:
    from magvla_data.video import VideoWriter

    with VideoWriter(tmp_path / "v.mp4", fps=10, codec="libsvtav1") as video:
        for k in range(3):
            video.write(np.full((96, 128, 3), 40 * k, np.uint8))
            assert realtime_threads() == []
    assert (tmp_path / "v.mp4").is_file() and os.sched_getscheduler(0) == os.SCHED_OTHER


@may_raise
def test_a_device_sdks_own_threads_keep_their_priority_under_a_watch() -> None:
    """The Touch's servo thread (started by OpenHaptics inside ``device_threads``) may run real-time by design; a
    robot's watch puts back an encoder's threads, never it."""
    from magvla_data.scheduling import RealtimeWatch, device_threads

    clock = [0.0]
    watch = RealtimeWatch(every_s=1.0, clock=lambda: clock[0])
    stop = threading.Event()
    raised = [threading.Event(), threading.Event()]
    tids: list[int] = []

    def servo(k: int) -> None:
        tids.append(threading.get_native_id())
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        raised[k].set()
        stop.wait(10)

    with device_threads():
        device = threading.Thread(target=servo, args=(0,))
        device.start()
        raised[0].wait(10)
    other = threading.Thread(target=servo, args=(1,))
    other.start()
    raised[1].wait(10)
    try:
        clock[0] = 2.0
        assert watch.check() == 1
        assert realtime_threads() == [tids[0]]  # the device's thread kept FIFO, the other was put back
    finally:
        demote(realtime_threads())
        stop.set()
        device.join()
        other.join()
