"""The one door to LeRobot's internals (dataset/lerobot_compat.py): the version it was written for, and each LeRobot
behaviour it relies on, pinned so that a LeRobot that changes one fails here by name."""

import inspect
import queue
import sys
import threading
from pathlib import Path

import pytest

from magvla_data.dataset import lerobot_compat
from magvla_data.dataset.build import BuildConfig, build_dataset
from magvla_data.errors import WrongEnvironment
from magvla_data.record.session import Session
from tests.synthetic import regular, write_episode

ROOT = Path(__file__).resolve().parents[2]


def test_the_installed_lerobot_is_the_one_the_module_was_written_for() -> None:
    import importlib.metadata

    assert importlib.metadata.version("lerobot") == lerobot_compat.LEROBOT_VERSION
    pins = [ln for ln in (ROOT / "pyproject.toml").read_text().splitlines() if '"lerobot' in ln and "==" in ln]
    assert pins and all(f"=={lerobot_compat.LEROBOT_VERSION}" in ln for ln in pins), pins


def test_another_lerobot_is_named_in_one_line() -> None:
    with pytest.raises(WrongEnvironment) as caught:
        lerobot_compat.check_version("0.7.0")
    message = str(caught.value)
    assert "\n" not in message and "lerobot 0.7.0 is installed" in message and "lerobot==0.6.1" in message
    lerobot_compat.check_version("0.6.1")


def test_build_dataset_with_another_lerobot_exits_1_naming_it_and_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import importlib.metadata

    from cli.main import main

    session = Session.open(tmp_path / "raw")
    for i in range(3):
        write_episode(session, "ABC"[i], regular(1.0))
    version = importlib.metadata.version
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.7.0" if name == "lerobot" else version(name))
    monkeypatch.delitem(sys.modules, "magvla_data.dataset.lerobot_compat")  # imported afresh: checked again
    code = main(["build-dataset", str(tmp_path / "raw"), "--out", str(tmp_path / "DS")])
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 1 and lines == [
        "magvla: error: lerobot 0.7.0 is installed; magvla's dataset writer is written for lerobot 0.6.1 "
        "(pip install lerobot==0.6.1)"
    ]
    assert not list(tmp_path.glob("DS*")) and not list(tmp_path.glob(".DS*"))


def test_lerobots_encoder_has_the_state_and_the_thread_the_build_uses() -> None:
    from lerobot.datasets.video_utils import StreamingVideoEncoder, _CameraEncoderThread

    encoder = StreamingVideoEncoder(fps=10)
    try:
        assert all(hasattr(encoder, name) for name in lerobot_compat._ENCODER_STATE)
        for method in ("start_episode", "feed_frame", "finish_episode", "cancel_episode", "close"):
            assert callable(getattr(encoder, method))
    finally:
        encoder.close()
    params = list(inspect.signature(_CameraEncoderThread.__init__).parameters)[1:]
    assert params == [
        "video_path", "fps", "video_encoder", "frame_queue", "result_queue", "stop_event", "encoder_threads"
    ]  # fmt: skip
    thread = _CameraEncoderThread(Path("x.mp4"), 10, None, queue.Queue(), queue.Queue(), threading.Event(), 1)  # type: ignore[arg-type]
    assert all(hasattr(thread, name) for name in params)  # what _Yuv420EncoderThread.run reads, as attributes


def test_the_writer_holds_its_encoder_where_install_encoder_replaces_it(tmp_path: Path) -> None:
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.video_utils import StreamingVideoEncoder

    features = {"observation.images.cam": {"dtype": "video", "shape": [8, 8, 3], "names": ["h", "w", "c"]}}
    ds = LeRobotDataset.create(
        "test/door", fps=10, features=features, root=tmp_path / "ds", use_videos=True, streaming_encoding=True,
        video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec="libsvtav1"),
    )  # fmt: skip
    assert type(ds.writer._streaming_encoder) is StreamingVideoEncoder
    lerobot_compat.install_encoder(ds)
    assert isinstance(ds.writer._streaming_encoder, lerobot_compat.Yuv420StreamingEncoder)
    with pytest.raises(RuntimeError, match="needs the writer's encoder from install_encoder"):
        ds.writer._streaming_encoder = StreamingVideoEncoder(fps=10)
        lerobot_compat.use_encoded(ds, None)  # type: ignore[arg-type]
    ds.writer._streaming_encoder.close()
    ds.finalize()


def test_lerobots_stats_path_is_where_order_stats_reads() -> None:
    from lerobot.datasets.utils import STATS_PATH

    assert str(STATS_PATH) == "meta/stats.json"


def test_episodes_are_written_without_the_per_row_embedding_pass_and_the_same_tables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import contextlib

    import datasets
    import pyarrow.parquet as pq
    from lerobot.datasets import dataset_writer

    from magvla_data.dataset import lerobot_compat

    session = Session.open(tmp_path / "raw")
    for i in range(3):
        write_episode(session, "ABC"[i], regular(1.5 + 0.5 * i))
    original = dataset_writer.embed_images
    calls: list[int] = []

    def counted(dataset: datasets.Dataset) -> datasets.Dataset:
        calls.append(len(dataset))
        return original(dataset)

    monkeypatch.setattr(dataset_writer, "embed_images", counted)
    build_dataset([tmp_path / "raw"], tmp_path / "ours", BuildConfig())
    assert calls == [] and dataset_writer.embed_images is counted  # skipped, and put back afterwards
    with monkeypatch.context() as m:
        m.setattr(lerobot_compat, "embedding_only_what_needs_it", contextlib.nullcontext)
        build_dataset([tmp_path / "raw"], tmp_path / "lerobots", BuildConfig())
    assert len(calls) == 3  # LeRobot's own pass, once per episode
    for split in ("train", "val", "test"):
        for part in ("data", "meta/episodes"):
            [ours] = (tmp_path / "ours" / split / part).rglob("*.parquet")
            [theirs] = (tmp_path / "lerobots" / split / part).rglob("*.parquet")
            assert pq.read_table(ours).equals(pq.read_table(theirs)), (split, part)
    with lerobot_compat.embedding_only_what_needs_it():  # a table with an image feature still gets LeRobot's pass
        images = datasets.Dataset.from_dict({"img": [None]}, features=datasets.Features({"img": datasets.Image()}))
        dataset_writer.embed_images(images)
    assert len(calls) == 4


def test_pixel_statistics_are_lerobots_running_quantile_statistics_bit_for_bit() -> None:
    """PixelQuantileStats against LeRobot's RunningQuantileStats on the same batches: a flat first frame (the range
    then grows, so the histograms are re-binned), microscope-like frames, a narrow one, a saturated one, and a
    float batch (LeRobot's own update); the running state after every update and the statistics at the end."""
    import numpy as np
    from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width

    rng = np.random.default_rng(0)
    frames = [np.full((96, 128, 3), 128, np.uint8)]
    frames += [rng.normal(180, 12, (96, 128, 3)).clip(0, 255).astype(np.uint8) for _ in range(6)]
    frames += [(frames[1] // 4 + 90).astype(np.uint8), np.where(frames[2] > 190, 255, 0).astype(np.uint8)]
    frames += [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)]  # downsampled as LeRobot does
    ours, theirs = lerobot_compat.PixelQuantileStats(), RunningQuantileStats()
    for rgb in frames:
        small = auto_downsample_height_width(rgb.transpose(2, 0, 1))
        batch = small.transpose(1, 2, 0).reshape(-1, small.shape[0])
        ours.update(batch)
        theirs.update(batch)
        for name in ("_mean", "_mean_of_squares", "_min", "_max"):
            np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name), err_msg=name)
        assert ours._count == theirs._count
    floats = rng.normal(0.5, 0.1, (64, 3))
    ours.update(floats)
    theirs.update(floats)
    expected, got = theirs.get_statistics(), ours.get_statistics()
    assert set(got) == set(expected)
    for key in expected:
        assert got[key].dtype == expected[key].dtype, key
        np.testing.assert_array_equal(got[key], expected[key], err_msg=key)
