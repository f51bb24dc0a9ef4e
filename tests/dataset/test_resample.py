from pathlib import Path

import numpy as np
import pytest

from magvla_data.dataset.resample import EpisodeDataError, resample
from magvla_data.labels import read_sidecar
from magvla_data.record.reader import read_episode
from magvla_data.record.session import Session
from tests.synthetic import regular, write_episode


def _resample(tmp_path: Path, frame_s: np.ndarray, **kw):
    session = Session.open(tmp_path / "raw")
    path = write_episode(session, "A", frame_s, **{k: v for k, v in kw.items() if k in ("state_fn", "labels")})
    raw = read_episode(path)
    opts = {k: v for k, v in kw.items() if k in ("allow_gaps", "tolerance_s")}
    return resample(raw, read_sidecar(path)["labels"], "raw/episode_000000", **opts), raw


def test_exact_10hz_grid_from_30hz_frames(tmp_path: Path) -> None:
    data, raw = _resample(tmp_path, regular(3.0))  # frames at 0 .. 2.9667 s
    assert len(data.phase) == 29  # grid 0.0 .. 2.9 (30 points), the last has no next state
    np.testing.assert_array_equal(data.frame_indices, np.arange(0, 87, 3))
    np.testing.assert_allclose(data.capture_time_s, np.arange(29) / 10, atol=1e-9)


def test_state_is_interpolated_at_the_capture_time_and_action_is_the_next_difference(tmp_path: Path) -> None:
    data, _ = _resample(tmp_path, regular(2.0) + 0.004)  # frames slightly after the report times
    expected = np.stack(
        [
            1000 + 100 * data.capture_time_s,
            np.full(len(data.phase), 2000.0),
            3000 - 50 * data.capture_time_s,
            4000 + 10 * data.capture_time_s,
        ],
        axis=1,
    )
    np.testing.assert_allclose(data.state_ticks, expected, atol=1e-2)
    np.testing.assert_allclose(data.action_ticks, np.tile([10.0, 0.0, -5.0, 1.0], (len(data.phase), 1)), atol=1e-2)


def test_dropped_frames_use_the_nearest_frame_within_the_tolerance(tmp_path: Path) -> None:
    frames = np.delete(regular(3.0), [30])  # the frame at 1.0 s is missing; 0.967 and 1.033 are 33 ms away
    with pytest.raises(EpisodeDataError, match="1 gap"):
        _resample(tmp_path, frames)
    frames = np.delete(regular(3.0), [30])
    data, raw = _resample(tmp_path / "b", frames, tolerance_s=0.035)
    assert data.gaps == 0 and len(data.phase) == 29


def test_gaps_can_be_bridged_when_allowed(tmp_path: Path) -> None:
    frames = np.concatenate([regular(1.0), regular(1.0) + 1.5])  # half a second without frames
    data, _ = _resample(tmp_path, frames, allow_gaps=True)
    assert data.gaps == 5  # grid times 1.0 .. 1.4 s have no frame within 20 ms


@pytest.mark.parametrize(
    ("frames", "message"),
    [
        (np.insert(regular(2.0), 10, regular(2.0)[10]), "duplicate frame timestamps"),
        (np.concatenate([regular(1.0), regular(1.0)]), "not monotonic"),
        (regular(2.0, fps=15.0), "camera runs at 15.0 Hz"),
        (regular(0.8), "needs 10 for a 4-frame history plus a 5-step action chunk"),
    ],
)
def test_bad_timelines_are_refused_with_the_cause(tmp_path: Path, frames: np.ndarray, message: str) -> None:
    with pytest.raises(EpisodeDataError, match=message) as info:
        _resample(tmp_path, frames)
    assert "raw/episode_000000" in str(info.value)


def test_nan_states_and_label_mismatch(tmp_path: Path) -> None:
    # a NaN state never reaches the resampler: the reader leaves the message out and names the episode damaged
    path = write_episode(
        Session.open(tmp_path / "nan"), "A", regular(2.0), state_fn=lambda t: np.array([np.nan, 0, 0, 0])
    )
    problems = read_episode(path).problems()
    assert len(problems) == 1 and "/manipulator/left message 0: field 'position_ticks[0]' must be number" in problems[0]
    assert "more like it" in problems[0]
    with pytest.raises(EpisodeDataError, match="phase labels for 60 frames"):
        _resample(tmp_path / "b", regular(2.0), labels=[0] * 10)


def test_history_frames_continue_the_grid_backwards_and_leave_the_kept_rows_as_they_were(tmp_path: Path) -> None:
    from magvla_data.record.curation import with_history

    session = Session.open(tmp_path / "raw")
    path = write_episode(session, "A", regular(4.0))
    recorded = read_episode(path)
    trim = (1.5, 4.0)
    kept, first = with_history(recorded, trim, 0.0)
    assert first == 0 and kept.frames[0].host_ns == 1_500_000_000  # no history: the plain trim
    labels = [0] * len(kept.frames)
    plain = resample(kept, labels, "k")
    raw, history = with_history(recorded, trim, 0.5)
    assert history == 15 and raw.frames[history].host_ns == 1_500_000_000  # 0.5 s of 30 Hz frames before it
    data = resample(raw, labels, "k", history_frames=history)
    assert data.history_rows == 5
    np.testing.assert_allclose(data.capture_time_s[:5], [1.0, 1.1, 1.2, 1.3, 1.4], atol=1e-9)
    np.testing.assert_array_equal(data.state_ticks[5:], plain.state_ticks)
    np.testing.assert_array_equal(data.action_ticks[5:], plain.action_ticks)
    np.testing.assert_array_equal(data.frame_indices[5:] - history, plain.frame_indices)
    np.testing.assert_allclose(data.action_ticks[4], plain.state_ticks[0] - data.state_ticks[4], atol=1e-3)
    assert (data.phase[:5] == plain.phase[0]).all()
    # an untrimmed episode has nothing before it
    assert with_history(recorded, None, 0.5)[1] == 0


def test_a_gap_in_the_history_ends_it_instead_of_being_bridged(tmp_path: Path) -> None:
    from magvla_data.record.curation import with_history

    session = Session.open(tmp_path / "raw")
    frames = np.delete(regular(4.0), [36])  # 1.2 s missing: the grid step there has no frame within 20 ms
    recorded = read_episode(write_episode(session, "A", frames))
    raw, history = with_history(recorded, (1.5, 4.0), 0.5)
    data = resample(raw, [0] * (len(raw.frames) - history), "k", history_frames=history)
    assert data.history_rows == 2 and data.gaps == 0  # 1.3 and 1.4 s
    np.testing.assert_allclose(data.capture_time_s[:2], [1.3, 1.4], atol=1e-9)
