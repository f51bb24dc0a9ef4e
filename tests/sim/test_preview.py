"""``magvla sim preview``'s library side (sim/preview.py): one episode rendered to an MP4 at the camera rate."""

from pathlib import Path

import av

from magvla_data.sim.preview import run_preview


def test_a_preview_is_the_episode_at_30_hz(tmp_path: Path) -> None:
    seen: list[float] = []
    summary = run_preview("A", 3, tmp_path / "a.mp4", max_duration_s=1.0, on_progress=seen.append)
    with av.open(str(tmp_path / "a.mp4")) as container:
        stream = container.streams.video[0]
        frames = sum(1 for _ in container.decode(video=0))
        assert (stream.width, stream.height) == (1280, 960)
    assert 29 <= frames <= 31 and summary.frames == frames  # 1 s of the 30 Hz camera
    assert seen and seen == sorted(seen) and seen[-1] <= 1.0 + 1e-6
