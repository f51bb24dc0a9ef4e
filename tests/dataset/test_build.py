import hashlib
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cli.main import app
from magvla_data.dataset.build import BuildConfig, DatasetBuildError, build_dataset, load_split
from magvla_data.labels import read_sidecar
from magvla_data.record.session import Session
from tests.synthetic import FAST_VIDEO, FAST_VIDEO_ARGS, regular, write_episode

runner = CliRunner()
DELTAS = {"observation.images.microscope": [-0.3, -0.2, -0.1, 0.0], "action": [0.0, 0.1, 0.2, 0.3, 0.4]}


@pytest.fixture(scope="module")
def built(sim_raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``sim_raw`` built through the CLI with the default codec (libsvtav1): what this module checks the videos of."""
    out = tmp_path_factory.mktemp("ds") / "DS"
    result = runner.invoke(
        app, ["build-dataset", str(sim_raw), "--out", str(out), "--seed", "0", "--include-timeout", "--json"]
    )
    assert result.exit_code == 0, result.output
    return out


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.suffix in (".parquet", ".mp4")
    }


def test_every_split_loads_with_a_4_frame_history_and_a_5_step_chunk(built: Path) -> None:
    split = json.loads((built / "split.json").read_text())
    assert split["summary"]["episodes"] == {"train": 2, "val": 1, "test": 1}
    for name in ("train", "val", "test"):
        ds = load_split(built, name, DELTAS)
        assert len(ds) == split["summary"]["frames"][name]
        item = ds[len(ds) // 2]
        assert tuple(item["observation.images.microscope"].shape) == (4, 3, 960, 1280)
        assert tuple(item["action"].shape) == (5, 4) and tuple(item["observation.state"].shape) == (4,)
        assert item["task"] in {e["prompt"] for e in split["episodes"].values()}
        assert int(item["phase"]) in (0, 1)


def test_frames_states_actions_and_phases_follow_the_raw_episodes(built: Path, sim_raw: Path) -> None:
    split = json.loads((built / "split.json").read_text())
    session = Session.open(sim_raw)
    for key, info in split["episodes"].items():
        entry = next(e for e in session.episodes if key.endswith(Path(e.file).stem))
        labels = read_sidecar(session.path_of(entry))["labels"]
        data = pd.concat(pd.read_parquet(p) for p in sorted((built / info["split"] / "data").rglob("*.parquet")))
        ep = data[data["episode_index"] == info["episode_index"]].sort_values("frame_index")
        assert len(ep) == info["frames"]
        state = np.stack(ep["observation.state"].to_numpy())
        action = np.stack(ep["action"].to_numpy())
        np.testing.assert_allclose(action[:-1], np.diff(state, axis=0), atol=1e-3)
        capture = np.stack(ep["capture_time_s"].to_numpy()).ravel()
        np.testing.assert_allclose(np.diff(capture), 0.1, atol=0.02)  # real capture times, ~10 Hz
        phase = np.stack(ep["phase"].to_numpy()).ravel()
        assert set(phase) <= {0, 1} and phase.tolist() == sorted(phase.tolist())
        assert phase.mean() == pytest.approx(np.mean(labels), abs=0.05)


def test_video_frames_are_the_source_frames_with_a_key_frame_every_gop(built: Path, sim_raw: Path) -> None:
    """The build's encoder (OpenCV's colour conversion in LeRobot's streaming encoder): what LeRobot decodes is the
    recorded JPEG to within the codec's loss, the key frames fall every ``gop`` frames, and the image statistics in
    the split's meta are those of the frames."""
    import av
    import cv2

    from magvla_data.record.reader import read_episode

    split = json.loads((built / "split.json").read_text())
    assert split["summary"]["gop"] == 10
    key, info = next((k, v) for k, v in split["episodes"].items() if v["split"] == "test")
    session = Session.open(sim_raw)
    entry = next(e for e in session.episodes if key.endswith(Path(e.file).stem))
    raw = read_episode(session.path_of(entry))
    ds = load_split(built, "test")
    video = next((built / "test" / "videos").rglob("*.mp4"))
    with av.open(str(video)) as container:
        keyframes = [i for i, packet in enumerate(container.demux(video=0)) if packet.is_keyframe]
    assert keyframes[:3] == [0, 10, 20]
    grid = json.loads((built / "test" / "meta" / "magvla.json").read_text())  # the split exists and is magvla's
    assert grid["split"] == "test"
    data = pd.concat(pd.read_parquet(p) for p in sorted((built / "test" / "data").rglob("*.parquet")))
    ep = data[data["episode_index"] == info["episode_index"]].sort_values("frame_index")
    start_ns = raw.frames[0].host_ns
    means = []
    for k in (0, 7, len(ep) - 1):
        t = float(np.asarray(ep["capture_time_s"].iloc[k]).ravel()[0])
        nearest = min(raw.frames, key=lambda f: abs((f.host_ns - start_ns) / 1e9 - t))
        source = cv2.cvtColor(cv2.imdecode(np.frombuffer(nearest.jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        decoded = (ds[int(ep["index"].iloc[k])]["observation.images.microscope"].numpy() * 255).transpose(1, 2, 0)
        mse = float(np.mean((decoded.astype(np.float64) - source.astype(np.float64)) ** 2))
        assert 10 * np.log10(255**2 / max(mse, 1e-9)) > 33.0, k  # PSNR in dB against the recorded frame
        means.append(source.reshape(-1, 3).mean(axis=0) / 255)
    stats = json.loads((built / "test" / "meta" / "stats.json").read_text())["observation.images.microscope"]
    mean = np.asarray(stats["mean"], dtype=float).ravel()
    assert mean.shape == (3,) and np.allclose(mean, np.mean(means, axis=0), atol=0.05)


def test_side_files_describe_the_dataset(built: Path) -> None:
    card = (built / "README.md").read_text()
    assert "| train | 2 |" in card and "Prompts used" in card
    units = json.loads((built / "train" / "meta" / "magvla.json").read_text())["units"]
    assert units["position_unit"] == "tick" and units["um_per_tick"] == [1.0]
    info = json.loads((built / "train" / "meta" / "info.json").read_text())
    assert info["fps"] == 10 and info["features"]["observation.state"]["names"][0] == "x_left"
    assert "phase" in info["features"] and not any(k.startswith("observation.phase") for k in info["features"])


def test_rebuild_is_identical_and_needs_overwrite(built: Path, sim_raw: Path, sim_ds: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetBuildError, match="already exists; pass --overwrite"):
        build_dataset([sim_raw], built, BuildConfig(include_timeout=True))
    # the shared sim_ds (the library, in another test's process) built again through the CLI, in this one
    again = tmp_path / "DS"
    args = ["build-dataset", str(sim_raw), "--out", str(again), "--seed", "0", "--include-timeout", *FAST_VIDEO_ARGS]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert _digest(again) == _digest(sim_ds)
    assert json.loads((again / "split.json").read_text()) == json.loads((sim_ds / "split.json").read_text())


def test_stats_are_written_in_the_feature_order(built: Path) -> None:
    """LeRobot aggregates the statistics over a set of names, whose order follows the string-hash seed: the build
    writes them in the features' order, so builds in two interpreters are byte-identical too."""
    for split in ("train", "val", "test"):
        features = list(json.loads((built / split / "meta" / "info.json").read_text())["features"])
        stats = json.loads((built / split / "meta" / "stats.json").read_text())
        assert list(stats) == [k for k in features if k in stats] and len(stats) >= 6


@pytest.mark.parametrize("after_frames", [30, 60])  # after the first episode is saved; in the second split
def test_a_build_that_dies_midway_leaves_no_output(docs_raw: Path, tmp_path: Path, after_frames: int) -> None:
    """Nothing is left behind: not the partial folder, nor what LeRobot's writers would flush into it later."""
    out = tmp_path / "DS"

    def die(done: int, total: int) -> None:
        if done > after_frames:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        build_dataset([docs_raw], out, BuildConfig(include_timeout=True, **FAST_VIDEO), on_progress=die)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_twelve_episodes_split_10_1_1_stratified(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    for i in range(12):
        write_episode(session, "ABC"[i % 3], regular(1.5))
    from magvla_data.dataset.collect import collect
    from magvla_data.dataset.split import stratified_split

    sources, _ = collect([tmp_path / "raw"], BuildConfig())
    split = stratified_split([s.key for s in sources], [s.task for s in sources], (60, 9, 6), seed=0)
    assert sorted(split.values()).count("train") == 10
    assert list(split.values()).count("val") == 1 and list(split.values()).count("test") == 1


def test_the_readers_hand_back_only_the_jpegs_the_grid_uses(tmp_path: Path) -> None:
    """4 episodes: read in worker processes; the 30 Hz frames the 10 Hz grid skips come back without their bytes
    (two thirds of a recording pickled, copied and held for nothing otherwise), the ones it uses whole."""
    session = Session.open(tmp_path / "raw")
    for i in range(4):
        write_episode(session, "ABC"[i % 3], regular(1.5))
    from magvla_data.dataset.collect import collect
    from magvla_data.record.reader import read_episode

    sources, _ = collect([tmp_path / "raw"], BuildConfig())
    for source in sources:
        recorded = read_episode(source.path).frames
        used = set(source.data.frame_indices.tolist())
        assert len(used) < len(recorded) == len(source.raw.frames)
        for i, (frame, original) in enumerate(zip(source.raw.frames, recorded, strict=True)):
            assert frame.jpeg == (original.jpeg if i in used else b"")
            assert (frame.host_ns, frame.seq) == (original.host_ns, original.seq)
        assert source.frame_shape == (960, 1280, 3)


@pytest.mark.parametrize(
    ("setup", "message"),
    [
        ("unlabelled", "no phase labels (run magvla label-phases first)"),
        ("two", "2 usable episode(s)"),
        ("nan", "field 'position_ticks[0]' must be number, got inf (and 86 more like it)"),
        ("fps", "camera runs at 20.0 Hz"),
    ],
)
def test_validation_errors_are_one_line_with_exit_2(tmp_path: Path, setup: str, message: str) -> None:
    session = Session.open(tmp_path / "raw")
    n = 2 if setup == "two" else 3
    for i in range(n):
        bad = i == 1
        write_episode(
            session,
            "A",
            regular(2.0, fps=20.0 if (setup == "fps" and bad) else 30.0),
            state_fn=(lambda t: np.array([np.inf, 0, 0, 0])) if (setup == "nan" and bad) else None,
            with_labels=not (setup == "unlabelled" and bad),
        )
    result = runner.invoke(app, ["build-dataset", str(tmp_path / "raw"), "--out", str(tmp_path / "DS")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    if setup != "two":
        assert "raw/episode_000001" in lines[0]
    assert not (tmp_path / "DS").exists()
    shutil.rmtree(tmp_path / "raw")


def test_a_long_output_name_that_the_filesystem_takes_builds(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    for i in range(3):
        write_episode(session, "ABC"[i], regular(1.0))
    out = tmp_path / ("D" * 245)
    result = runner.invoke(app, ["build-dataset", str(tmp_path / "raw"), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    assert (out / "split.json").is_file() and sorted(p.name for p in tmp_path.iterdir()) == sorted(["raw", out.name])


def test_overwrite_replaces_only_a_dataset(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    for i in range(3):
        write_episode(session, "ABC"[i], regular(1.0))
    (tmp_path / "notes.txt").write_text("mine")
    args = ["build-dataset", str(tmp_path / "raw"), "--overwrite", "--out"]
    result = runner.invoke(app, [*args, str(tmp_path / "notes.txt")])
    assert result.exit_code == 2 and "is a file" in result.stderr and (tmp_path / "notes.txt").read_text() == "mine"
    assert runner.invoke(app, [*args, str(tmp_path / "DS")]).exit_code == 0
    assert runner.invoke(app, [*args, str(tmp_path / "DS")]).exit_code == 0  # a dataset is replaced
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no .old-PID, no .partial-PID


def test_a_camera_mode_other_than_1280x960_is_built_at_its_own_shape(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    for task in "ABC":
        write_episode(session, task, regular(1.5), frame_shape=(480, 640))
    out = tmp_path / "ds"
    build_dataset([tmp_path / "raw"], out, BuildConfig())
    for split in ("train", "val", "test"):
        info = json.loads((out / split / "meta" / "info.json").read_text())
        assert info["features"]["observation.images.microscope"]["shape"] == [480, 640, 3]
    frame = load_split(out, "train")[0]["observation.images.microscope"]
    assert tuple(frame.shape) == (3, 480, 640)  # LeRobot decodes the video at the recorded size
    assert "(480x640x3 video)" in (out / "README.md").read_text()


def test_image_size_stores_the_frames_resized_as_the_env_observes_them(tmp_path: Path) -> None:
    """--image-width/--image-height: the videos hold the recorded frames through ``frames.resize_frame`` (what
    ``--env.image_width`` gives a policy in closed loop), the features, card and summary say the size; a size larger
    than the recording or given by one side is refused in one line, exit 2, before anything is written."""
    from magvla_data.frames import resize_frame
    from magvla_data.jpeg import decode_jpeg
    from magvla_data.record.reader import read_episode

    session = Session.open(tmp_path / "raw")
    for task in "ABC":
        write_episode(session, task, regular(1.5))
    out = tmp_path / "ds"
    args = ["build-dataset", str(tmp_path / "raw"), "--out", str(out), *FAST_VIDEO_ARGS, "--json"]
    result = runner.invoke(app, [*args, "--image-width", "160", "--image-height", "120"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["image_size_px"] == [160, 120]
    info = json.loads((out / "test" / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.microscope"]["shape"] == [120, 160, 3]
    assert "(120x160x3 video, the recorded frames resized (INTER_AREA))" in (out / "README.md").read_text()
    key = next(k for k, v in json.loads((out / "split.json").read_text())["episodes"].items() if v["split"] == "test")
    raw = read_episode(
        Session.open(tmp_path / "raw").path_of(next(e for e in session.episodes if key.endswith(Path(e.file).stem)))
    )
    decoded = (load_split(out, "test")[0]["observation.images.microscope"].numpy() * 255).transpose(1, 2, 0)
    rgb = decode_jpeg(raw.frames[0].jpeg)
    assert rgb is not None and rgb.shape == (960, 1280, 3)
    expected = resize_frame(rgb, 160, 120).astype(np.float64)
    mse = float(np.mean((decoded.astype(np.float64) - expected) ** 2))
    assert 10 * np.log10(255**2 / max(mse, 1e-9)) > 30.0  # the resized recorded frame, to within the codec's loss
    for more, says in (
        (["--image-width", "1600", "--image-height", "1200"], "1600x1200 px is larger than .* recorded 1280x960"),
        (["--image-width", "160"], "--image-width/--image-height: needs both the width and the height"),
        (["--image-width", "161", "--image-height", "120"], "width must be an even number of pixels >= 16, got 161"),
    ):
        refused = runner.invoke(app, [*args[:3], str(tmp_path / "ds2"), *args[4:], *more])
        assert refused.exit_code == 2 and len(refused.stderr.strip().splitlines()) == 1, refused.output
        assert re.search(says, refused.stderr), refused.stderr
        assert not (tmp_path / "ds2").exists()


def test_two_camera_modes_in_one_build_are_refused_naming_the_episode(tmp_path: Path) -> None:
    session = Session.open(tmp_path / "raw")
    for task in "AB":
        write_episode(session, task, regular(1.5))
    write_episode(session, "C", regular(1.5), frame_shape=(480, 640))
    with pytest.raises(DatasetBuildError, match=r"raw/episode_000002: frames of 640x480 px, but raw/episode_000000"):
        build_dataset([tmp_path / "raw"], tmp_path / "ds", BuildConfig())
    assert not (tmp_path / "ds").exists()


def test_a_trimmed_episode_is_built_after_history_only_rows_of_what_came_before(history_ds: Path) -> None:
    """The half second before the kept span (an intervention's lead-in before its takeover) becomes 5 rows with
    history_only = 1 ahead of the kept rows, which are the rows a build without history gives; LeRobot reads it."""
    from magvla_data.dataset.collect import collect
    from tests.conftest import TRIM_S, history_state

    split = json.loads((history_ds / "split.json").read_text())
    info = split["episodes"]["RAW2/episode_000000"]
    assert info["split"] == "train" and info["history_rows"] == 5
    assert split["summary"]["history_rows"] == {"train": 5, "val": 0, "test": 0}
    assert split["summary"]["history_s"] == 0.5
    assert all(v["history_rows"] == 0 for k, v in split["episodes"].items() if k.startswith("RAW/"))
    data = pd.concat(pd.read_parquet(p) for p in sorted((history_ds / "train" / "data").rglob("*.parquet")))
    ep = data[data["episode_index"] == info["episode_index"]].sort_values("frame_index")
    flags = np.stack(ep["history_only"].to_numpy()).ravel()
    assert flags.tolist() == [1] * 5 + [0] * (len(ep) - 5) and len(ep) == info["frames"]
    capture = np.stack(ep["capture_time_s"].to_numpy()).ravel()
    np.testing.assert_allclose(capture[:6], TRIM_S + np.arange(-5, 1) / 10, atol=1e-6)
    state = np.stack(ep["observation.state"].to_numpy())
    np.testing.assert_allclose(state[:6], history_state(capture[:6]), atol=1e-2)  # the motion before the trim
    # the kept rows are exactly what a build without the history gives
    root = history_ds.parent
    (without,) = [s for s in collect([root / "RAW", root / "RAW2"], BuildConfig(history_s=0))[0] if "RAW2" in s.key]
    assert without.data.history_rows == 0
    np.testing.assert_array_equal(state[5:], without.data.state_ticks)
    np.testing.assert_array_equal(np.stack(ep["action"].to_numpy())[5:], without.data.action_ticks)
    ds = load_split(history_ds, "train", DELTAS)  # LeRobot's own reader: the video has a frame per row
    assert len(ds) == split["summary"]["frames"]["train"]
    assert "history_only" in ds.meta.features and "history_only" in (history_ds / "README.md").read_text()


def test_history_s_is_checked_and_reaches_the_build(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--history-s must be in 0..10 s"):
        BuildConfig(history_s=-1)
    result = runner.invoke(app, ["build-dataset", str(tmp_path), "--out", str(tmp_path / "DS"), "--history-s", "11"])
    assert result.exit_code == 2 and "--history-s must be in 0..10 s" in result.output


def test_a_holdout_count_a_task_cannot_spare_is_refused_before_any_episode_is_read(
    sim_raw: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Task A has 30 prompt variants, B and C 20: 25 held out suits a session of A alone, not sim_raw (A, B, C, A).
    The count is checked against the tasks the manifests name, before the episodes are read (seconds of work)."""
    import magvla_data.dataset.collect as collect
    from magvla_data.errors import BadInput

    monkeypatch.setattr(collect, "_read_all", lambda *_: pytest.fail("episodes were read"))
    for count, task in ((25, "B"), (99, "A")):
        with pytest.raises(BadInput, match=rf"^--holdout-prompts must be in 0\.\.\d+ for task {task}, got {count}$"):
            build_dataset([sim_raw], tmp_path / "DS", BuildConfig(holdout_prompts=count, include_timeout=True))
    assert not (tmp_path / "DS").exists()
