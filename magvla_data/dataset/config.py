"""The dataset build's settings (``BuildConfig``), checked when made, and its error (``DatasetBuildError``)."""

from __future__ import annotations

from dataclasses import dataclass

from magvla_data.contract import DATASET_FPS
from magvla_data.errors import BadInput, ConfigError
from magvla_data.frames import frame_size_error

FPS = DATASET_FPS
VIDEO_CODECS = ("h264", "libsvtav1", "hevc")
DEFAULT_CRF = {"h264": 23, "libsvtav1": 30, "hevc": 28}
_X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower", "veryslow")
PRESETS = {"libsvtav1": tuple(str(p) for p in range(14)), "h264": _X264_PRESETS, "hevc": _X264_PRESETS}
DUPLICATES = ("refuse", "drop", "keep")


class DatasetBuildError(BadInput):
    """Input that cannot be built; the message names the episode or path and the cause."""


@dataclass(frozen=True)
class BuildConfig:
    """A dataset build.

    Args:
        ratio: A ratio, not counts: train:val:test share of the episodes (60:9:6 gives 60/9/6 of 75). Val and
            test get their rounded share and at least one episode each, so small sessions round: 4 episodes give
            2/1/1 at 60:9:6, 3:1:1 or 2:1:1. The summary prints the counts.
        seed: Seed of the split and of the prompt assignment.
        fps: Target rate, Hz (the camera's 30 Hz divided by a whole number).
        tolerance_s: Largest distance from a grid time to the frame used for it, s.
        allow_gaps: Bridge video gaps with the nearest frame instead of refusing the episode.
        vcodec: Video codec: libsvtav1 (default: smallest files at the same quality), h264, hevc (docs/dataset.md).
        crf: Video quality; the codec's usual value when not given (libsvtav1 30, h264 23, hevc 28).
        preset: Encoder speed against file size at the same crf: libsvtav1 0-13 (None: LeRobot's 12), h264 and
            hevc ultrafast ... veryslow (None: the codec's medium): h264 ultrafast builds in a fraction of
            libsvtav1's time, into larger files (docs/dataset.md has the measured trade-off).
        gop: Key-frame interval, frames. LeRobot's default is 2; 10 (one key frame a second at 10 Hz) encodes
            twice as fast at a third of the size at the same quality, for a slower random seek
            (docs/benchmarks.md); magvla's loader decodes each video once, in order, into its frame cache.
        holdout_prompts: Prompt variants per task kept out of training (val and test use only those).
        include_recovered: Also use episodes rebuilt after a crash (magvla recover).
        include_timeout: Also use episodes that --max-duration ended before success (status timeout).
        skip_damaged: Leave out episodes that fail their integrity check (listed in the summary) instead of
            refusing the build.
        overwrite: Replace an existing output (only a magvla dataset folder).
        select: Only these episodes of a session: SESSION:RANGES, e.g. RAW:0-3,7 (repeat for more sessions;
            sessions not named give all their episodes).
        exclude: Leave these episodes out: SESSION:RANGES, e.g. RAW:5 (repeatable).
        duplicates: Episodes holding the same recording (content hash): refuse (default), drop (keep the first),
            keep (all, in the first one's split, so none can leak from train into test).
        license: License in the card's front matter (an SPDX-style id the hub knows, e.g. cc-by-4.0).
        train_only: A session (path or folder name) whose episodes all go to train, outside the split (e.g. extra
            demonstrations that must leave val and test as they were; repeatable). Intervention episodes
            (rollout --corrections) always do.
        history_s: Of a trimmed episode (an intervention's takeover, a curation trim), keep this many seconds
            before the kept span as history-only rows (history_only = 1): the first samples' frame and state
            history as the policy then saw it, not padded; never samples or metric rows. 0 pads instead.
        no_language_columns: Leave out LeRobot's language columns (the phases as subtasks, docs/dataset.md): for
            LeRobot 0.6.1's lerobot-dataset-viz, whose loader cannot batch them.
        image_width: Store the frames this many pixels wide (with image_height; None: as recorded), resized with
            INTER_AREA as ``--env.image_width`` observes them: for policies that take the frame as it is, such as
            LeRobot's ACT (docs/results.md, the peer benchmark).
        image_height: Store the frames this many pixels high (with image_width; None: as recorded).
    """

    ratio: tuple[int, int, int] = (60, 9, 6)
    seed: int = 0
    fps: int = FPS
    tolerance_s: float = 0.02
    allow_gaps: bool = False
    vcodec: str = "libsvtav1"
    crf: int | None = None
    preset: str | None = None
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
    no_language_columns: bool = False
    image_width: int | None = None
    image_height: int | None = None

    def __post_init__(self) -> None:
        if (why := frame_size_error(self.image_width, self.image_height)) is not None:
            raise ConfigError(f"--image-width/--image-height: {why}")
        if not 0 <= self.history_s <= 10:
            raise ConfigError(f"--history-s must be in 0..10 s, got {self.history_s!r}")
        if self.duplicates not in DUPLICATES:
            raise ConfigError(f"--duplicates must be one of {', '.join(DUPLICATES)}, got {self.duplicates!r}")
        if self.vcodec not in VIDEO_CODECS:
            raise ConfigError(f"--vcodec must be one of {', '.join(VIDEO_CODECS)}, got {self.vcodec!r}")
        if self.preset is not None and self.preset not in PRESETS[self.vcodec]:
            raise ConfigError(
                f"--preset for {self.vcodec} must be one of {', '.join(PRESETS[self.vcodec])}, got {self.preset!r}"
            )
        if not 1 <= self.gop <= 300:
            raise ConfigError(f"--gop must be in 1..300 frames, got {self.gop!r}")
        if self.fps < 1 or 30 % self.fps:
            raise ConfigError(f"fps must divide the camera's 30 Hz, got {self.fps!r}")
        if not 0 < self.tolerance_s < 0.5 / self.fps:
            raise ConfigError(f"tolerance_s must be in (0, {0.5 / self.fps}) s")

    def stored_shape(self, recorded: tuple[int, int, int]) -> tuple[int, int, int]:
        """(H, W, 3) of the dataset's frames, for episodes recorded at ``recorded`` (H, W, 3)."""
        if self.image_width is None or self.image_height is None:
            return recorded
        return (self.image_height, self.image_width, recorded[2])
