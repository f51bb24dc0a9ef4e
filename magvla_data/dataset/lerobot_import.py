"""A LeRobot dataset recorded on magvla's robots, as a raw magvla session: ``magvla import-lerobot``.

    LeRobot dataset (lerobot-record; lerobot-rollout's dagger, sentry or highlight on magvla_sim / magvla_rig)
      ──► its episodes; where it has LeRobot's ``intervention`` column, each run of intervention frames (an
          operator's correction) on its own
      ──► one raw episode each, as the recorders write them: the microscope frames (through the recorders' JPEG),
          both arms' positions (``observation.state``) and the commands (the action: a target, or the state plus a
          delta) at the dataset's timestamps; a correction is an intervention episode (its takeover at its start)
      ──► label-phases, build-dataset and train, as any session (intervention episodes go to train)

LeRobot's timestamps are ``frame_index / fps``, not capture times: the episode's metadata says so
(``imported_from``). Nothing of the dataset is executed; its paths are LeRobot's own, under its folder.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.contract import (
    ACTION_KEY,
    ARMS,
    DATASET_FPS,
    IMAGE_KEY,
    RECORD_QUALITY,
    ROBOT_ACTION_NAMES,
    ROBOT_STATE_NAMES,
    STATE_KEY,
    TASKS,
    check_task,
)
from magvla_data.dataset.videos import video_file
from magvla_data.dataset.write import quiet_lerobot
from magvla_data.errors import BadInput, ConfigError
from magvla_data.paths import inside
from magvla_data.record.episode import EpisodeOrigin, RecordingEpisode
from magvla_data.record.intervention import InterventionEpisode, Takeover
from magvla_data.record.session import Session
from magvla_data.record.sink import manipulator_payload, policy_command_messages
from magvla_data.record.streams import LeadInBuffer
from magvla_data.rig.interfaces import CameraFrame, ManipulatorState

INTERVENTION_KEY = "intervention"  # LeRobot's dagger tags each frame: True while the operator corrects
SIMULATED_ROBOT = "magvla_sim"


class LeRobotImportError(BadInput):
    """A folder that is not a LeRobot dataset of magvla's robots; the message names it and the cause."""


@dataclass(frozen=True)
class ImportConfig:
    """What ``magvla import-lerobot`` makes of a LeRobot dataset.

    Args:
        task: The task the dataset was recorded on: A, B or C (LeRobot keeps only its free-text task).
        rig_config: The lab rig's config (rig.yaml: the scales) for a dataset of ``magvla_rig``; a ``magvla_sim``
            dataset takes the simulator's own.
        all_frames: Import whole episodes also where the dataset has an intervention column (default: only the
            operator's corrections, one episode each).
        min_frames: Shortest run of frames imported (shorter corrections are skipped, and listed).
        jpeg_quality: JPEG quality of the stored microscope frames.
        operator: Who drove it, recorded with every episode (default: ``lerobot``).
    """

    task: str | None = None
    rig_config: Path | None = None
    all_frames: bool = False
    min_frames: int = 10
    jpeg_quality: int = RECORD_QUALITY
    operator: str | None = None

    def __post_init__(self) -> None:
        if self.task is None:
            raise ConfigError(f"--task is needed: the task the dataset was recorded on ({', '.join(TASKS)})")
        check_task(self.task, "task")
        if isinstance(self.min_frames, bool) or not isinstance(self.min_frames, int) or self.min_frames < 2:
            raise ConfigError(f"min_frames must be an integer >= 2, got {self.min_frames!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")


@dataclass(frozen=True)
class Run:
    """Rows ``first``..``last`` (dataset indices, inclusive) of LeRobot episode ``episode``."""

    episode: int
    first: int
    last: int
    intervention: bool

    @property
    def frames(self) -> int:
        return self.last - self.first + 1


def _features(root: Path) -> tuple[dict[str, Any], str, int]:
    """The dataset's features, robot type and fps from ``meta/info.json``, checked against magvla's robots."""
    info_path = root / "meta" / "info.json"
    if not root.is_dir():
        raise LeRobotImportError(f"{root}: no such folder")
    if not info_path.is_file():
        raise LeRobotImportError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    try:
        info = json.loads(info_path.read_text())
        features, robot, fps = info["features"], str(info.get("robot_type") or ""), int(info["fps"])
    except (ValueError, KeyError, TypeError) as exc:
        raise LeRobotImportError(f"{info_path}: not LeRobot dataset metadata ({exc})") from None
    if not isinstance(features, dict) or not all(isinstance(v, dict) for v in features.values()):
        raise LeRobotImportError(f"{info_path}: features is not LeRobot's map of feature name to its description")
    if str(info.get("codebase_version", "")) != "v3.0":
        raise LeRobotImportError(f"{info_path}: LeRobot dataset format {info.get('codebase_version')!r}, not v3.0")
    names = {key: features.get(key, {}).get("names") for key in (STATE_KEY, ACTION_KEY)}
    if names[STATE_KEY] != ROBOT_STATE_NAMES:
        raise LeRobotImportError(
            f"{root}: {STATE_KEY} is {names[STATE_KEY]}, not magvla's {', '.join(ROBOT_STATE_NAMES)} "
            "(recorded on a magvla robot?)"
        )
    if names[ACTION_KEY] not in (ROBOT_STATE_NAMES, ROBOT_ACTION_NAMES):
        raise LeRobotImportError(
            f"{root}: {ACTION_KEY} is {names[ACTION_KEY]}, neither magvla's targets ({', '.join(ROBOT_STATE_NAMES)}) "
            f"nor its deltas ({', '.join(ROBOT_ACTION_NAMES)})"
        )
    if IMAGE_KEY not in features:
        raise LeRobotImportError(f"{root}: no {IMAGE_KEY} (the microscope camera)")
    if fps < DATASET_FPS:
        raise LeRobotImportError(f"{root}: recorded at {fps} fps, below the {DATASET_FPS} Hz of training")
    return features, robot, fps


def runs(episode_index: np.ndarray, intervention: np.ndarray | None, all_frames: bool) -> list[Run]:
    """The runs of rows to import: each episode whole, or each run of intervention rows within it."""
    out = []
    edges = np.flatnonzero(np.diff(episode_index)) + 1
    for rows in np.split(np.arange(len(episode_index)), edges):
        if not len(rows):
            continue
        episode = int(episode_index[rows[0]])
        if intervention is None or all_frames:
            flagged = intervention is not None and bool(intervention[rows].any())
            out.append(Run(episode, int(rows[0]), int(rows[-1]), flagged))
            continue
        flags = intervention[rows].astype(np.int8)
        starts = np.flatnonzero(np.diff(np.concatenate([[0], flags])) == 1)
        ends = np.flatnonzero(np.diff(np.concatenate([flags, [0]])) == -1)
        out += [Run(episode, int(rows[s]), int(rows[e]), True) for s, e in zip(starts, ends, strict=True)]
    return out


class LeRobotSource:
    """A LeRobot dataset of magvla's robots, read through LeRobot's public ``LeRobotDataset``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.features, self.robot_type, self.fps = _features(self.root)
        quiet_lerobot()
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

        repo_id = f"local/{self.root.name}"
        self._check_files(LeRobotDatasetMetadata(repo_id, root=self.root))
        self.dataset = LeRobotDataset(repo_id, root=self.root, video_backend="pyav")
        table = self.dataset.hf_dataset.with_format("numpy")
        self.state_ticks = np.asarray(table[STATE_KEY], dtype=float)  # (N, 4)
        self.action = np.asarray(table[ACTION_KEY], dtype=float)  # (N, 4)
        self.timestamp_s = np.asarray(table["timestamp"], dtype=float)
        self.episode_index = np.asarray(table["episode_index"], dtype=np.int64)
        self.task_index = np.asarray(table["task_index"], dtype=np.int64)
        tasks = self.dataset.meta.tasks  # task string -> its task_index
        self.tasks = {int(i): str(text) for text, i in zip(tasks.index, tasks["task_index"], strict=True)}
        self.intervention = (
            np.asarray(table[INTERVENTION_KEY]).reshape(-1).astype(bool) if INTERVENTION_KEY in self.features else None
        )
        self.targets_are_positions = self.features[ACTION_KEY]["names"] == ROBOT_STATE_NAMES
        for name, values in ((STATE_KEY, self.state_ticks), (ACTION_KEY, self.action)):
            if not np.isfinite(values).all():
                raise LeRobotImportError(f"{self.root}: NaN or Inf in {name}")

    def _check_files(self, meta: Any) -> None:
        """Every data and video file LeRobot will open stays inside the folder (its templates and each episode's
        chunk and file index, as LeRobot fills them in)."""
        where = f"{self.root / 'meta' / 'info.json'}: data_path"
        template = meta.info.get("data_path")
        for episode in meta.episodes:
            try:
                relative = str(template).format(
                    chunk_index=int(episode["data/chunk_index"]), file_index=int(episode["data/file_index"])
                )
            except (KeyError, IndexError, ValueError, TypeError) as exc:
                raise LeRobotImportError(
                    f"{where}: {template!r} is not LeRobot's data path template ({exc!r})"
                ) from None
            inside(self.root, relative, where)
            if self.features[IMAGE_KEY].get("dtype") == "video":
                video_file(self.root, meta.info, episode)

    def targets_ticks(self, row: int) -> np.ndarray:
        """Row ``row``'s commanded target (4,) ticks: the action, or the state plus the action's delta."""
        return self.action[row] if self.targets_are_positions else self.state_ticks[row] + self.action[row]

    def frame_rgb(self, row: int) -> np.ndarray:
        """Row ``row``'s microscope frame (H, W, 3) uint8 RGB, decoded by LeRobot."""
        import av

        try:
            image = self.dataset[row][IMAGE_KEY]  # (3, H, W) float in [0, 1]
        except (OSError, av.FFmpegError) as exc:
            raise LeRobotImportError(f"{self.root}: the frame of row {row} does not decode ({exc})") from None
        return image.clamp(0, 1).mul(255).round().byte().permute(1, 2, 0).contiguous().numpy()

    def task_text(self, row: int) -> str:
        """Row ``row``'s task string, from LeRobot's task table (no frame decoded)."""
        return self.tasks[int(self.task_index[row])]


def _origin(source: LeRobotSource, config: ImportConfig) -> tuple[EpisodeOrigin, str]:
    """The episodes' origin (the simulator's or the lab rig's scales) and the session's backend."""
    operator, task = config.operator or "lerobot", str(config.task)  # (checked: one of A, B, C)
    clock = {"master_clock": "LeRobot timestamps (frame_index / fps)"}  # the recorders' clocks are not known here
    if source.robot_type == SIMULATED_ROBOT:
        from magvla_data.sim.rig import SimRigConfig

        simulated = EpisodeOrigin.simulated(SimRigConfig(task=task), operator, master_ns=0, realtime=True)
        return dataclasses.replace(simulated, clock_offsets=clock), "sim"
    if config.rig_config is None:
        raise LeRobotImportError(
            f"{source.root}: recorded on {source.robot_type or 'an unnamed robot'}, not {SIMULATED_ROBOT}: "
            "give the lab rig's config (--rig-config rig.yaml) for its scales"
        )
    from magvla_data.rig.config import load_rig_config

    hardware = EpisodeOrigin.hardware(load_rig_config(config.rig_config), task, operator)
    return dataclasses.replace(hardware, clock_offsets=clock), "hardware"


def _write(session: Session, source: LeRobotSource, run: Run, origin: EpisodeOrigin, config: ImportConfig) -> int:
    """Write ``run`` as one raw episode of ``session``; its index."""
    t0_s = source.timestamp_s[run.first]

    def host_ns(row: int) -> int:  # the episode's clock: LeRobot's timestamps from the run's first frame
        return int(round((source.timestamp_s[row] - t0_s) * 1e9))

    imported = {
        "format": "lerobot",
        "robot_type": source.robot_type,
        "episode_index": run.episode,
        "rows": [run.first, run.last],
        "fps": source.fps,
        "task": source.task_text(run.first),
        "clock": "LeRobot timestamps (frame_index / fps), not capture times",
    }
    episode: RecordingEpisode
    if run.intervention:
        takeover = Takeover(0, "lerobot-dagger", "an operator's correction in LeRobot's dagger", ARMS, "")
        episode = InterventionEpisode(
            session,
            LeadInBuffer(0.0),
            takeover,
            origin,
            config.jpeg_quality,
            with_ground_truth=False,
            extra_meta={"imported_from": imported, "camera_fps": source.fps},
        )
    else:
        episode = RecordingEpisode(
            session,
            origin,
            0,
            jpeg_quality=config.jpeg_quality,
            extra_meta={"imported_from": imported, "camera_fps": source.fps},
        )
    with episode:
        sink = episode.sink
        for seq, row in enumerate(range(run.first, run.last + 1)):
            now = host_ns(row)
            state = source.state_ticks[row]
            for arm, name in enumerate(ARMS):
                report = ManipulatorState(now, seq, np.array([*state[2 * arm : 2 * arm + 2], 0.0]), busy=False)
                sink.json(f"/manipulator/{name}", manipulator_payload(report, now), seq=seq)
            for topic, payload in policy_command_messages(state, source.targets_ticks(row).reshape(2, 2), now):
                sink.json(topic, payload)
            sink.frame(CameraFrame(now, seq, source.frame_rgb(row)))
        end = host_ns(run.last) + int(1e9 / source.fps)
        entry = episode.finish("complete", None, end, duration_s=run.frames / source.fps)
    return entry.index


def import_lerobot(
    root: Path,
    out: Path,
    config: ImportConfig,
    on_start: Callable[[int], None] | None = None,
    on_episode: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Import the LeRobot dataset at ``root`` into the session ``out`` (created, or appended to); the summary."""
    source = LeRobotSource(root)
    origin, backend = _origin(source, config)
    chosen = runs(source.episode_index, source.intervention, config.all_frames)
    kept = [r for r in chosen if r.frames >= config.min_frames]
    skipped = [_row(r) | {"why": f"{r.frames} frames < {config.min_frames}"} for r in chosen if r not in kept]
    if on_start is not None:
        on_start(len(kept))
    written = []
    with Session.open(out, backend=backend, owner="magvla import-lerobot") as session:
        if session.backend != backend:
            raise LeRobotImportError(f"{out}: a {session.backend} session; this dataset's episodes are {backend}")
        for run in _each(kept, on_episode):
            index = _write(session, source, run, origin, config)
            written.append({"episode": index, **_row(run)})
    return {
        "dataset": str(root),
        "session": str(out),
        "robot_type": source.robot_type,
        "fps": source.fps,
        "episodes": written,
        "skipped": skipped,
    }


def _row(run: Run) -> dict[str, Any]:
    """A run as the summary lists it."""
    return {"lerobot_episode": run.episode, "rows": [run.first, run.last], "frames": run.frames,
            "intervention": run.intervention}  # fmt: skip


def _each(items: list[Run], on_item: Callable[[], None] | None) -> Iterator[Run]:
    for item in items:
        yield item
        if on_item is not None:
            on_item()
