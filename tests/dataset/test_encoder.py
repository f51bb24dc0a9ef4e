"""The build's video encoder (dataset/encoder.py): LeRobot's streaming encoder with OpenCV's colour conversion
gives the frames and the image statistics that LeRobot's own path gives."""

from pathlib import Path

import numpy as np
import pytest

from magvla_data.dataset.lerobot_compat import Yuv420StreamingEncoder, install_encoder, use_encoded
from magvla_data.dataset.write import quiet_lerobot

KEY = "observation.images.cam"


def _frames(n: int = 12) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    base = np.zeros((96, 128, 3), np.uint8)
    base[..., 0] = np.linspace(0, 255, 128, dtype=np.uint8)[None, :]
    base[..., 1] = np.linspace(0, 255, 96, dtype=np.uint8)[:, None]
    frames = []
    for k in range(n):
        f = base.copy()
        f[20:40, 10 + 5 * k : 30 + 5 * k] = (230, 40, 40)  # a moving red square
        frames.append(np.clip(f.astype(int) + rng.integers(-3, 4, f.shape), 0, 255).astype(np.uint8))
    return frames


def _build(root: Path, ours: bool) -> tuple[np.ndarray, dict]:
    quiet_lerobot()
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {KEY: {"dtype": "video", "shape": [96, 128, 3], "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create(
        "test/enc", fps=10, features=features, root=root, use_videos=True, streaming_encoding=True,
        video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec="libsvtav1", crf=20, g=2),
    )  # fmt: skip
    if ours:
        install_encoder(ds)
        assert isinstance(ds.writer._streaming_encoder, Yuv420StreamingEncoder)
    for frame in _frames():
        ds.add_frame({KEY: frame, "task": "t"})
    ds.save_episode()
    ds.finalize()
    loaded = LeRobotDataset("test/enc", root=root, video_backend="pyav")
    decoded = np.stack([(loaded[i][KEY].numpy().transpose(1, 2, 0) * 255).round() for i in range(len(loaded))])
    return decoded, loaded.meta.episodes_stats if hasattr(loaded.meta, "episodes_stats") else loaded.meta.stats


def test_frames_and_statistics_match_lerobots_own_encoder(tmp_path: Path) -> None:
    ours, ours_stats = _build(tmp_path / "ours", ours=True)
    theirs, theirs_stats = _build(tmp_path / "theirs", ours=False)
    source = np.stack(_frames()).astype(float)
    assert ours.shape == theirs.shape == source.shape
    psnr = lambda a, b: 10 * np.log10(255**2 / np.mean((a - b) ** 2))  # noqa: E731
    assert psnr(ours, source) > 35 and psnr(ours, theirs) > 40  # the same conversion, up to rounding
    for stat in ("mean", "std", "min", "max"):
        np.testing.assert_allclose(np.asarray(ours_stats[KEY][stat]), np.asarray(theirs_stats[KEY][stat]), atol=2e-3)


def test_install_refuses_a_dataset_without_a_streaming_encoder() -> None:
    class NoEncoder:
        writer = None

    with pytest.raises(RuntimeError, match="no streaming encoder"):
        install_encoder(NoEncoder())


def test_image_stats_on_their_own_thread_are_lerobots_running_stats_exactly() -> None:
    from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width

    from magvla_data.dataset.encoder import _ImageStats

    frames = np.random.default_rng(0).integers(0, 255, (5, 480, 640, 3), dtype=np.uint8)
    reference = RunningQuantileStats()
    ours = _ImageStats()
    for rgb in frames:
        small = auto_downsample_height_width(rgb.transpose(2, 0, 1))
        reference.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
        ours.add(rgb)
    expected, got = reference.get_statistics(), ours.result()
    assert set(got) == set(expected)
    for key in expected:
        np.testing.assert_array_equal(got[key], expected[key])  # the same updates in the same order: bit for bit
    assert not ours._thread.is_alive()
    idle = _ImageStats()  # an episode of fewer than two frames: no statistics, the thread still ends
    idle.close()
    assert not idle._thread.is_alive()


def test_an_announced_episode_takes_lerobots_sample_of_its_frames_for_the_statistics() -> None:
    from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width, sample_indices

    from magvla_data.dataset.encoder import _ImageStats

    frames = np.random.default_rng(1).integers(0, 255, (250, 60, 80, 3), dtype=np.uint8)
    taken = sample_indices(len(frames))
    assert len(taken) == 100  # LeRobot's default path: 100 frames of an episode of up to ~500
    reference = RunningQuantileStats()
    for i in taken:
        small = auto_downsample_height_width(frames[i].transpose(2, 0, 1))
        reference.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
    ours = _ImageStats(frames=len(frames))
    for rgb in frames:
        ours.add(rgb)
    expected, got = reference.get_statistics(), ours.result()
    for key in expected:
        np.testing.assert_array_equal(got[key], expected[key])
    wrong = _ImageStats(frames=12)  # announced 12, given 11: a bug in the caller, never silent statistics
    for rgb in frames[:11]:
        wrong.add(rgb)
    with pytest.raises(RuntimeError, match="announced with 12 frames but has 11"):
        wrong.result()


def test_the_build_announces_each_episodes_length_to_the_encoder(tmp_path: Path, monkeypatch) -> None:
    from magvla_data.dataset import encoder
    from magvla_data.dataset.build import BuildConfig, build_dataset
    from magvla_data.record.session import Session
    from tests.synthetic import regular, write_episode

    session = Session.open(tmp_path / "raw")
    for i, seconds in enumerate((1.5, 2.0, 2.5)):
        write_episode(session, "ABC"[i], regular(seconds))
    announced: list[int | None] = []
    original = encoder._ImageStats.__init__

    def spy(self, frames: int | None = None) -> None:
        announced.append(frames)
        original(self, frames)

    monkeypatch.setattr(encoder._ImageStats, "__init__", spy)
    summary = build_dataset([tmp_path / "raw"], tmp_path / "DS", BuildConfig())
    assert sorted(announced) == [14, 19, 24] == sorted(summary["frames"].values())  # type: ignore[type-var]


def _build_ahead(root: Path, frames: list[np.ndarray], fed: int | None = None) -> Path:
    """``_build``'s dataset with the episode's video from ``EncodeAhead`` (and ``fed`` frames through add_frame)."""
    quiet_lerobot()
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from magvla_data.dataset.encoder import EncodeAhead

    encoder = RGBEncoderConfig(vcodec="libsvtav1", crf=20, g=2)
    features = {KEY: {"dtype": "video", "shape": [96, 128, 3], "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create(
        "test/enc", fps=10, features=features, root=root, use_videos=True, streaming_encoding=True,
        video_backend="pyav", rgb_encoder=encoder,
    )  # fmt: skip
    install_encoder(ds)
    with EncodeAhead(10, encoder, root.parent / f"{root.name}.encoding", threads=1) as ahead:
        use_encoded(ds, ahead.submit(lambda: iter(frames), len(frames)))
        stand_in = np.broadcast_to(np.zeros((), np.uint8), (96, 128, 3))  # not read: the encoder has the frames
        for _ in range(len(frames) if fed is None else fed):
            ds.add_frame({KEY: stand_in, "task": "t"})
        ds.save_episode()
    ds.finalize()
    return root


def test_an_episode_encoded_ahead_is_the_one_the_streaming_path_makes(tmp_path: Path) -> None:
    _build(tmp_path / "streamed", ours=True)
    _build_ahead(tmp_path / "ahead", _frames())
    for name in ("streamed", "ahead"):
        assert not list((tmp_path / name).glob("tmp*")), "no temporary folder is left in the dataset"
    videos = [sorted((tmp_path / name / "videos").rglob("*.mp4")) for name in ("streamed", "ahead")]
    assert len(videos[0]) == len(videos[1]) == 1
    assert videos[0][0].read_bytes() == videos[1][0].read_bytes()  # the same codec, options and frames: same bytes
    stats = [(tmp_path / name / "meta" / "stats.json").read_text() for name in ("streamed", "ahead")]
    assert stats[0] == stats[1]
    assert not list((tmp_path / "ahead.encoding").iterdir())


def test_an_episode_encoded_ahead_with_other_frames_than_fed_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="the video encoded ahead has 12 frames, the episode 11"):
        _build_ahead(tmp_path / "ahead", _frames(), fed=11)
    assert not list((tmp_path / "ahead.encoding").iterdir())  # the refused video is removed


def test_encode_ahead_reports_a_failing_episode_and_stops_the_others_when_closed(tmp_path: Path, capfd) -> None:
    import gc
    import threading

    from lerobot.configs.video import RGBEncoderConfig

    from magvla_data.dataset.encoder import EncodeAhead

    started = threading.Event()

    def bad():
        yield _frames(1)[0]
        raise ValueError("frame 1 is not a decodable JPEG")

    def endless():
        frame = _frames(1)[0]
        while True:
            started.set()
            yield frame

    temp = tmp_path / "encoding"
    ahead = EncodeAhead(10, RGBEncoderConfig(vcodec="libsvtav1", crf=20, g=2), temp, workers=2, threads=1)
    failing, running, queued = ahead.submit(bad, 2), ahead.submit(endless, 10**9), ahead.submit(endless, 1)
    with pytest.raises(ValueError, match="not a decodable JPEG"):
        failing.result(timeout=60)
    assert started.wait(60)
    ahead.close()  # stops the running one at its next frame, drops the queued one
    assert queued.cancelled() or isinstance(queued.exception(), Exception)
    assert running.done() and running.exception() is not None
    assert not list(temp.iterdir())  # no temporary video is left
    del failing, running, queued  # their tracebacks hold the codecs: freed here, not at the interpreter's exit
    gc.collect()
    assert "Svt[error]" not in capfd.readouterr().err  # each stopped encoder got its end of stream


@pytest.mark.parametrize(("cores", "workers", "threads"), [(1, 1, 1), (2, 2, 1), (16, 2, 8)])
def test_encode_ahead_shares_the_cores_among_its_encoders(
    monkeypatch, tmp_path: Path, cores: int, workers: int, threads: int
) -> None:
    from lerobot.configs.video import RGBEncoderConfig

    from magvla_data.dataset import encoder

    monkeypatch.setattr(encoder.os, "cpu_count", lambda: cores)
    with encoder.EncodeAhead(10, RGBEncoderConfig(vcodec="libsvtav1"), tmp_path) as ahead:
        assert (ahead.workers, ahead.threads) == (workers, threads)
        options = ahead.rgb_encoder.get_codec_options(ahead.threads, as_strings=True)
        assert f"lp={threads}" in options["svtav1-params"]  # what the codec is given
