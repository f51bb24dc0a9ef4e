"""One preprocessing path: a frame at control time reaches the backbone as the loader's frame does."""

from pathlib import Path

import av
import numpy as np
import pytest
import torch

from magvla_data.contract import IMAGE_KEY
from magvla_data.jpeg import RECORD_QUALITY, as_recorded
from magvla_data.record.reader import read_episode
from magvla_data.record.sink import RecordSink
from magvla_data.record.writer import EPISODE_META_KEYS, FORMAT_VERSION, EpisodeWriter
from magvla_data.rig.interfaces import CameraFrame
from magvla_data.sim.rig import SimRig, SimRigConfig
from magvla_model.data import SplitData
from magvla_model.preprocess import ObservationConfig, to_model_input
from magvla_model.runtime import PolicyController
from tests.model.conftest import TINY_BACKBONES, make_policy


def _full_frames(split: Path, n: int) -> np.ndarray:
    """The first n frames of the split's first video at full resolution, as LeRobot's decoder gives them."""
    video = sorted((split / "videos" / IMAGE_KEY).rglob("*.mp4"))[0]
    with av.open(str(video)) as container:
        frames = []
        for frame in container.decode(video=0):
            frames.append(frame.to_ndarray(format="rgb24"))
            if len(frames) == n:
                break
    return np.stack(frames)


@pytest.mark.parametrize("backbone", TINY_BACKBONES)
def test_the_runtime_input_of_a_recorded_frame_is_the_loaders(backbone: str, sim_ds: Path) -> None:
    """Qwen, Gemma and MiniCPM alike: the controller resizes as the loader does (Gemma and MiniCPM used to let
    their processor resize the full 1280x960 frame at control time, a frame the loader never gave in training)."""
    policy = make_policy("act", backbone)
    size = policy.config.backbone.image_size
    loader = SplitData(sim_ds / "train", size)
    full = _full_frames(sim_ds / "train", 3)
    assert full.shape[1:] == (960, 1280, 3)
    controller = PolicyController(policy, "Push the cargo into the top outlet.", jpeg_quality=None)  # recorded
    for row in range(3):
        controller.observe(full[row], np.full(4, 5000.0))
        model_input = controller.frames[-1][1]
        assert model_input.shape == (size, size, 3)
        np.testing.assert_array_equal(model_input, np.asarray(loader.frames[row]))
    controller.infer()
    with torch.no_grad():
        from_loader = policy.backbone.encode_frames(np.asarray(loader.frames[:3]))
    from_controller = [controller.cache._store[i] for i in (0, 1, 2)]  # ids: the step each frame came at
    for a, b in zip(from_loader, from_controller, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # the vision tower saw the same pixels


def test_control_frames_go_through_the_recorders_jpeg(tmp_path: Path) -> None:
    """A simulated frame at control time gets the pixels the recorder keeps of it: written by the recorder's
    sink into an episode file and read back, it equals the controller's JPEG round trip bit for bit."""
    rig = SimRig(SimRigConfig(task="B", seed=3))
    raw = rig.render()
    meta = {k: None for k in EPISODE_META_KEYS} | {"format_version": FORMAT_VERSION, "software_version": "test"}
    meta |= {"task": "B", "clock_offsets": {"wall_minus_master_ns": 0}, "start_host_ns": 0}
    writer = EpisodeWriter(tmp_path / "episode_000000.mcap", meta)
    sink = RecordSink(writer, threaded=False, jpeg_quality=RECORD_QUALITY)
    sink.frame(CameraFrame(host_ns=1, seq=0, image=raw))
    sink.close()
    writer.close({"status": "complete", "reason": None, "end_host_ns": 2, "frames": 1, "dropped_frames": 0,
                  "camera_stalls": 0, "stalls": 0, "summary": None})  # fmt: skip
    recorded = read_episode(tmp_path / "episode_000000.mcap").frames[0].decode()
    np.testing.assert_array_equal(as_recorded(raw, RECORD_QUALITY), recorded)
    assert not np.array_equal(recorded, raw)  # the JPEG changed it: uncompressed frames are not what was trained on
    observe = ObservationConfig(image_size=56)
    np.testing.assert_array_equal(observe(raw), to_model_input(recorded, 56))
    np.testing.assert_array_equal(ObservationConfig(56, jpeg_quality=None)(raw), to_model_input(raw, 56))


def test_observation_config_validates() -> None:
    with pytest.raises(ValueError, match="jpeg-quality must be in 1..100"):
        ObservationConfig(56, jpeg_quality=0)
    with pytest.raises(ValueError, match="image_size"):
        ObservationConfig(0)
