"""The cached split loader: the windows LeRobot's delta_timestamps would give, frames decoded once."""

from pathlib import Path

import numpy as np
import pytest

from magvla_data.dataset.build import load_split
from magvla_model.data import AugmentConfig, DataError, SplitData, augment


def test_windows_match_lerobot_delta_timestamps(sim_ds: Path) -> None:
    data = SplitData(sim_ds / "train", 56)
    ds = load_split(sim_ds, "train", {"observation.state": [-0.3, -0.2, -0.1, 0.0], "action": [0, 0.1, 0.2, 0.3, 0.4]})
    first_ep_end = int(data.ep_end[0])
    for t in (0, 2, 10, first_ep_end - 2, first_ep_end - 1, first_ep_end, len(data) - 1):
        item = ds[t]
        b = data.batch(np.array([t]))
        np.testing.assert_allclose(b["state_history"][0].numpy(), item["observation.state"].numpy())
        valid = ~item["action_is_pad"].numpy()
        np.testing.assert_array_equal(b["action_valid"][0].numpy(), valid)
        np.testing.assert_allclose(b["actions"][0].numpy()[valid], item["action"].numpy()[valid])
        assert (b["actions"][0].numpy()[~valid] == 0).all()  # past the end the arms stop
        assert int(b["phase"][0]) == int(item["phase"])
        assert b["prompts"][0] == item["task"]


def test_history_repeats_the_first_frame_at_an_episode_start(sim_ds: Path) -> None:
    data = SplitData(sim_ds / "train", 56)
    second = int(data.ep_end[0])  # the second episode's first row
    assert data.window_rows(second + 1, 4).tolist() == [second, second, second, second + 1]
    assert data.window_rows(second + 5, 4).tolist() == list(range(second + 2, second + 6))


def test_frames_are_the_decoded_video_resized(sim_ds: Path) -> None:
    import cv2

    data = SplitData(sim_ds / "val", 56)
    ds = load_split(sim_ds, "val")
    for t in (0, len(data) // 2, len(data) - 1):
        full = (ds[t]["observation.images.microscope"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
        expected = cv2.resize(full, (56, 56), interpolation=cv2.INTER_AREA)
        assert np.abs(data.frames[t].astype(int) - expected.astype(int)).max() <= 2


def test_decoded_frames_are_cached_and_rebuilt_when_the_video_changes(sim_ds: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first = SplitData(sim_ds / "test", 56, cache_dir=cache)
    stamp = (cache / "frames_56.npy").stat().st_mtime_ns
    again = SplitData(sim_ds / "test", 56, cache_dir=cache)
    assert (cache / "frames_56.npy").stat().st_mtime_ns == stamp  # reused, not decoded again
    np.testing.assert_array_equal(np.asarray(first.frames), np.asarray(again.frames))
    meta = cache / "frames_56.json"
    meta.write_text(meta.read_text().replace('"rows"', '"rows_old"'))
    SplitData(sim_ds / "test", 56, cache_dir=cache)
    assert (cache / "frames_56.npy").stat().st_mtime_ns != stamp


def test_stats_come_from_the_split_itself(sim_ds: Path) -> None:
    data = SplitData(sim_ds / "train", 56)
    s = data.stats()
    np.testing.assert_allclose(s["state_mean"], data.state.mean(0), rtol=1e-6)
    np.testing.assert_allclose(s["action_std"], data.action.std(0), rtol=1e-6)
    np.testing.assert_array_equal(s["state_min"], data.state.min(0))  # the range the state envelope keeps to
    np.testing.assert_array_equal(s["state_max"], data.state.max(0))


def test_copycat_error_is_how_wrong_holding_the_last_step_is(sim_ds: Path) -> None:
    data = SplitData(sim_ds / "train", 56)
    e = data.copycat_error()
    std = np.maximum(data.action.std(0), 1e-3)
    assert e.shape == (len(data),) and (e >= 0).all()
    for t in [0, 1, 7, int(data.ep_end[0]) - 2, int(data.ep_end[0]) - 1, len(data) - 1]:  # starts, ends, middle
        rows = [r for r in range(t, t + data.chunk) if r < data.ep_end[t]]
        last = data.action[t - 1] if t - 1 >= data.ep_start[t] else np.zeros(4, np.float32)
        expected = np.mean([np.abs((data.action[r] - last) / std).mean() for r in rows])
        assert e[t] == pytest.approx(expected, rel=1e-5), t
    # where the arms keep their motion exactly, copying is right: e = 0
    held = SplitData(sim_ds / "train", 56)
    held.action = np.tile(np.array([[3.0, -2.0, 0.5, 1.0]], np.float32), (len(held), 1))
    inside = np.flatnonzero(np.arange(len(held)) - 1 >= held.ep_start)
    np.testing.assert_allclose(held.copycat_error()[inside], 0.0, atol=1e-6)
    assert (held.copycat_error()[held.ep_start == np.arange(len(held))] > 0).all()  # a start: from rest


def test_augmentation_is_seeded_and_scales_whole_samples() -> None:
    frames = np.full((4, 8, 8, 3), 100, np.uint8)
    cfg = AugmentConfig(brightness=(1.1, 1.1), brightness_p=1.0, contrast_p=0.0)
    out = augment(frames, cfg, np.random.default_rng(0))
    assert (out == 110).all()
    a = augment(frames, AugmentConfig(), np.random.default_rng(3))
    b = augment(frames, AugmentConfig(), np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="brightness"):
        AugmentConfig(brightness=(1.2, 1.1))


def test_not_a_dataset_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"no meta/info.json"):
        SplitData(tmp_path, 56)


def test_history_only_rows_are_history_for_the_samples_after_them_and_never_samples(history_ds: Path) -> None:
    data = SplitData(history_ds / "train", 56)
    history = np.flatnonzero(~np.isin(np.arange(len(data)), data.samples))
    assert len(history) == 5 and len(data.samples) == len(data) - 5
    first = int(history[-1]) + 1  # the trimmed episode's first kept row
    assert data.ep_start[first] == history[0]  # the history rows belong to its episode
    b = data.batch(np.array([first]))
    assert b["frame_ids"][0] == list(range(first - 3, first + 1))  # real frames before it, not the first repeated
    steps = np.diff(b["state_history"][0].numpy(), axis=0)
    np.testing.assert_allclose(steps, np.tile([20.0, 0.0, -10.0, 5.0], (3, 1)), atol=1e-2)  # the motion before
    # the normalisation stats and the copycat error see the samples only; the error at the first kept row is
    # measured against the motion before the trim (+20 ticks a step, then -30: a keyframe), not against rest
    s = data.stats()
    np.testing.assert_allclose(s["action_mean"], data.action[data.samples].mean(0), rtol=1e-6)
    np.testing.assert_array_equal(s["state_min"], data.state[data.samples].min(0))
    assert not np.allclose(s["action_mean"], data.action.mean(0))
    std = np.maximum(data.action[data.samples].std(0), 1e-3)
    rows = [r for r in range(first, first + data.chunk) if r < data.ep_end[first]]
    expected = np.mean([np.abs((data.action[r] - data.action[first - 1]) / std).mean() for r in rows])
    assert data.copycat_error()[first] == pytest.approx(expected, rel=1e-5)


def test_a_split_built_before_the_column_has_every_row_a_sample(sim_ds: Path, tmp_path: Path) -> None:
    import shutil

    import pyarrow.parquet as pq

    split = tmp_path / "train"
    shutil.copytree(sim_ds / "train", split)
    for f in (split / "data").rglob("*.parquet"):  # as magvla built it before history_only existed
        table = pq.read_table(f)
        pq.write_table(table.drop_columns(["history_only"]), f)
    data = SplitData(split, 56, cache_dir=tmp_path / "cache")
    np.testing.assert_array_equal(data.samples, np.arange(len(data)))
    assert data.stats() == SplitData(sim_ds / "train", 56).stats()
