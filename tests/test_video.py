"""MP4 writing (video.py): the file appears only when complete; a failure leaves nothing under the name."""

from pathlib import Path

import av
import numpy as np
import pytest

from magvla_data.video import VideoWriter


def test_the_file_appears_complete_and_holds_every_frame(tmp_path: Path) -> None:
    out = tmp_path / "clip.mp4"
    with VideoWriter(out, fps=30) as video:
        for k in range(12):
            video.write(np.full((48, 64, 3), 20 * k % 255, np.uint8))
            assert not out.exists()  # only the partial file while writing
    assert video.frames == 12 and not list(tmp_path.glob(".*.partial"))
    with av.open(str(out)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == 12 and frames[0].shape == (48, 64, 3)
    assert abs(int(frames[5].mean()) - 100) <= 3  # the content, not just the count


def test_an_error_while_writing_leaves_no_file(tmp_path: Path) -> None:
    out = tmp_path / "clip.mp4"
    with pytest.raises(RuntimeError, match="stop"), VideoWriter(out, fps=30) as video:
        video.write(np.zeros((48, 64, 3), np.uint8))
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


def test_a_missing_folder_is_named_with_the_users_path(tmp_path: Path) -> None:
    with pytest.raises(OSError) as info:  # FFmpeg opens the file at the first packet, or at the end
        video = VideoWriter(tmp_path / "nowhere" / "clip.mp4", fps=30)
        video.write(np.zeros((48, 64, 3), np.uint8))
        video.close()
    assert info.value.filename == str(tmp_path / "nowhere" / "clip.mp4")
