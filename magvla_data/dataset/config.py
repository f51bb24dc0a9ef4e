"""The dataset build's settings (``BuildConfig``), checked when made, and its error (``DatasetBuildError``)."""

from __future__ import annotations

from dataclasses import dataclass

from magvla_data.contract import DATASET_FPS
from magvla_data.errors import BadInput, ConfigError

FPS = DATASET_FPS
VIDEO_CODECS = ("h264", "libsvtav1", "hevc")
DEFAULT_CRF = {"h264": 23, "libsvtav1": 30, "hevc": 28}
DUPLICATES = ("refuse", "drop", "keep")


class DatasetBuildError(BadInput):
    """Input that cannot be built; the message names the episode or path and the cause."""


@dataclass(frozen=True)
class BuildConfig:
    """A dataset build.

    Args:
        ratio: Share of the episodes in train : val : test (a ratio; see ``split.split_counts`` for rounding).
        seed: Seed of the split and the prompt assignment.
        fps: Target rate, Hz.
        tolerance_s: Largest distance from a grid time to the frame used for it, s.
        allow_gaps: Build episodes with video gaps (the nearest frame is used) instead of refusing them.
        vcodec: Video codec (LeRobot encoder name); libsvtav1 by default, chosen by measurement (docs/dataset.md).
        crf: Video quality; None takes the codec's usual value (libsvtav1 30, h264 23, hevc 28).
        gop: Key-frame interval, frames. LeRobot's default is 2; 10 (one key frame a second at 10 Hz) encodes
            twice as fast and a third the size at the same quality, for a slower random seek
            (docs/benchmarks.md); magvla's loader decodes each video once, in order, into its frame cache.
        holdout_prompts: Prompt variants per task kept out of training (val/test use only those).
        include_recovered: Also use episodes rebuilt after a crash.
        include_timeout: Also use episodes that ``--max-duration`` ended before success.
        skip_damaged: Leave out episodes that fail their integrity check (listed in the summary's ``dropped``)
            instead of refusing the build.
        overwrite: Replace an existing output (only a magvla dataset folder).
        select: ``SESSION:RANGES`` specs (``RAW:0-3,7``): a session named here gives only those episodes.
        exclude: ``SESSION:RANGES`` specs of episodes to leave out.
        duplicates: Episodes holding the same recording (content hash): ``refuse`` the build, ``drop`` all but
            the first, or ``keep`` them all in the first one's split (so none can leak from train into test).
        license: License in the card's front matter (an SPDX-style id the hub knows, e.g. cc-by-4.0).
        train_only: Sessions (paths or folder names) whose episodes all go to train; the split is drawn over the
            others (extra demonstrations that must not change val and test). Intervention episodes always train.
        history_s: Of a trimmed episode, the recording's last seconds before the kept span become history-only
            rows (``history_only`` = 1): the frames and states the first kept samples' history windows reach back
            to, as a policy in control then saw them (an intervention's lead-in before the takeover), never
            samples or metric rows themselves. 0 pads those windows with the span's first row instead.
    """

    ratio: tuple[int, int, int] = (60, 9, 6)
    seed: int = 0
    fps: int = FPS
    tolerance_s: float = 0.02
    allow_gaps: bool = False
    vcodec: str = "libsvtav1"
    crf: int | None = None
    gop: int = 10
    holdout_prompts: int = 0
    include_recovered: bool = False
    include_timeout: bool = False
    skip_damaged: bool = False
    overwrite: bool = False
    select: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    duplicates: str = "refuse"
    license: str = "cc-by-4.0"
    train_only: tuple[str, ...] = ()
    history_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0 <= self.history_s <= 10:
            raise ConfigError(f"--history-s must be in 0..10 s, got {self.history_s!r}")
        if self.duplicates not in DUPLICATES:
            raise ConfigError(f"--duplicates must be one of {', '.join(DUPLICATES)}, got {self.duplicates!r}")
        if self.vcodec not in VIDEO_CODECS:
            raise ConfigError(f"--vcodec must be one of {', '.join(VIDEO_CODECS)}, got {self.vcodec!r}")
        if not 1 <= self.gop <= 300:
            raise ConfigError(f"--gop must be in 1..300 frames, got {self.gop!r}")
        if self.fps < 1 or 30 % self.fps:
            raise ConfigError(f"fps must divide the camera's 30 Hz, got {self.fps!r}")
        if not 0 < self.tolerance_s < 0.5 / self.fps:
            raise ConfigError(f"tolerance_s must be in (0, {0.5 / self.fps}) s")
