"""``magvla record --backend sim``: unattended recording of the scripted operator on the simulated rig.

It is the lab rig's recording loop (``hw_recorder.record_episodes``) over the simulator's devices
(``rig/simulated.py``), one rig per episode (seed = session seed + episode index):

    SimulatedClock (or, --realtime, the wall clock) ──► the loop's 120 Hz waits step the simulator
      the scripted operator at the Touch devices' place presses the episode button at the layout and again
      ``hold_s`` after the cargo reached the goal; the rig's teleop mappings drive the arms
      the loop logs /haptic, /command, /manipulator, /microscope/image (a frame when one is due),
      /sim/ground_truth, and each episode's summary from the simulator's truth

On the simulated clock the session runs faster than real time and the streams are the same on every run, and the
physics is step for step that of ``sim.episode.run_episode``; with ``realtime=True`` the same loop waits on the
wall clock (host times from ``time.monotonic_ns()``, the writer on its own thread, as with hardware), the simulator
following it.

Faults (``FaultPlan``) are injected at a time of one episode: a lost manipulator or haptic device (all motion stops,
the episode is kept and marked aborted, the session goes on with the next layout), a camera stall (marked when longer
than 0.5 s), an occlusion of the cargo, a cargo that drifts or sticks (episodes whose labels come out wrong, to
measure the labeller's flags) or a full disk (the session ends with a clear error; earlier episodes are untouched).
"""

from __future__ import annotations

import dataclasses
import errno
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from magvla_data.errors import BadInput, ConfigError
from magvla_data.pacing import SimulatedClock, SteppedClock
from magvla_data.record.curation import Curation
from magvla_data.record.episode import RecordConfig
from magvla_data.record.hw_recorder import RecordedEpisode, record_episodes
from magvla_data.record.reader import RawEpisodeError, read_episode
from magvla_data.record.session import FINISHED, EpisodeEntry, Session
from magvla_data.record.sink import lag_stats_ms
from magvla_data.record.writer import DiskFullError
from magvla_data.rig.config import SimulatorConfig
from magvla_data.rig.hardware import HardwareRig
from magvla_data.rig.interfaces import CameraFrame, DeviceLostError
from magvla_data.rig.simulated import simulated_rig_config
from magvla_data.sim.operator import style_for

FAULT_KINDS = (
    "manipulator_lost",
    "haptic_lost",
    "camera_stall",
    "occlusion",
    "cargo_drift",
    "cargo_stick",
    "disk_full",
)
OCCLUSION_RADII = 2.2  # an occlusion hides a disc this many cargo radii wide around the cargo (debris, a bubble)
DRIFT_UM_S = 250.0  # a cargo drift carries the cargo along the channel this fast (a flow, a bump)


@dataclass(frozen=True)
class FaultPlan:
    """A fault injected into one simulated episode.

    Args:
        kind: One of ``FAULT_KINDS``.
        episode: Index (within this run) of the episode it hits.
        at_s: Episode time at which it happens, s.
        arm: 0 left, 1 right (device faults).
        duration_s: How long a lasting fault lasts, s: a camera stall, an occlusion (the cargo hidden in the
            frames), a cargo drift (the cargo carried along the channel towards the goal at ``DRIFT_UM_S``, as by
            a flow or a bump, whatever the robot does: motion the robot did not make) or a cargo stick (the cargo
            held where it is, as on a rough patch: the robot pushes and slips against it).
    """

    kind: str
    episode: int = 0
    at_s: float = 2.0
    arm: int = 0
    duration_s: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"unknown fault {self.kind!r}; choose one of {', '.join(FAULT_KINDS)}")
        if self.arm not in (0, 1):
            raise ConfigError(f"FaultPlan.arm must be 0 (left) or 1 (right), got {self.arm!r}")
        if not (math.isfinite(self.at_s) and math.isfinite(self.duration_s)) or self.at_s < 0 or self.duration_s <= 0:
            raise ConfigError("FaultPlan.at_s must be a finite number >= 0 and duration_s > 0")
        if self.episode < 0:
            raise ConfigError(f"FaultPlan.episode must be >= 0, got {self.episode!r}")


def _fault_active(faults: list[FaultPlan], kind: str, t_s: float) -> bool:
    """Whether a fault of ``kind`` that lasts (a camera stall, an occlusion) is under way at episode time ``t_s``."""
    return any(f.kind == kind and f.at_s <= t_s < f.at_s + f.duration_s for f in faults)


def _move_cargo(rig: Any, faults: list[FaultPlan], t_s: float, stuck_at: Any) -> Any:
    """Before a physics step: a cargo drift sets the cargo moving along the channel, a cargo stick holds it where
    the stick began (returned, None once it is over)."""
    cargo = rig.world.cargo
    if _fault_active(faults, "cargo_drift", t_s):
        path = rig.phantom.centreline
        s_um, _ = path.project(np.asarray(cargo.position))
        cargo.velocity = tuple(path.tangent_at(s_um) * DRIFT_UM_S)
    if not _fault_active(faults, "cargo_stick", t_s):
        return None
    stuck_at = tuple(cargo.position) if stuck_at is None else stuck_at
    cargo.position, cargo.velocity = stuck_at, (0.0, 0.0)
    return stuck_at


def _occluded(image: np.ndarray, rig: Any) -> np.ndarray:
    """The frame with the cargo hidden under a disc of the frame's mean colour (``OCCLUSION_RADII`` wide)."""
    import cv2

    out = np.array(image, copy=True)
    um_per_px = rig.config.render.um_per_px
    centre = np.round(np.asarray(rig.world.cargo.position) / um_per_px).astype(int)
    radius = int(round(OCCLUSION_RADII * rig.config.world.cargo_radius_um / um_per_px))
    pixels = out.shape[0] * out.shape[1]  # numpy's mean, from cv2's exact integer sums
    colour = tuple(int(c / pixels) for c in cv2.sumElems(out)[: out.shape[-1]])
    cv2.circle(out, (int(centre[0]), int(centre[1])), radius, colour, -1, cv2.LINE_AA)
    return out


@dataclass(frozen=True)
class SimRecordConfig(RecordConfig):
    """An unattended simulated recording: ``RecordConfig``'s fields (one episode and the operator "scripted"
    unless given), and what only a simulated rig has.

    Args:
        seed: Seed of the first simulated episode's layout (episode k uses seed + k).
        realtime: Pace the simulation to the wall clock (the master clock then is the host's monotonic clock, and
            the writer runs in a thread).
        style: Scripted operator style (None: drawn per episode from its seed).
        allow_duplicates: Record even when an episode repeats a kept one of the session (same task, seed and
            operator: the simulator is deterministic, so it would be the same episode); refused by default.
        hold_s: The episode ends this long after the cargo enters the goal, s.
        faults: Faults to inject.
        force_cue_n_per_un: Haptic cue on the simulated Touch, N per uN of magnetic force on the robot (0: off;
            capped at 0.5 N), along the hand direction that moves the arm with that force.
    """

    DEFAULT_OPERATOR: ClassVar[str] = "scripted"

    seed: int = 0
    realtime: bool = False
    style: str | None = None
    allow_duplicates: bool = False
    hold_s: float = 0.5
    faults: tuple[FaultPlan, ...] = field(default_factory=tuple)
    force_cue_n_per_un: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        self.simulator()  # the simulator's fields are checked where they are defined, before anything is created
        if self.style is not None:
            style_for(0, self.style)  # unknown styles are refused before anything is created

    def simulator(self, seed: int = 0) -> SimulatorConfig:
        """The simulated rig's ``simulator`` section for the episode of layout ``seed`` (it starts at the layout)."""
        return SimulatorConfig(
            task=self.task,
            seed=seed,
            style=self.style,
            settle_s=0.0,
            hold_s=self.hold_s,
            force_cue_n_per_un=self.force_cue_n_per_un,
        )

    @property
    def episode_count(self) -> int:
        """The episodes this recording makes: ``episodes``, or one."""
        return self.episodes if self.episodes is not None else 1


@dataclass
class EpisodeResult:
    entry: EpisodeEntry
    frame_lag_ms: dict[str, float]
    dropped_ticks: int  # control ticks the loop dropped after it stalled


def record_sim_session(
    out: Path,
    config: SimRecordConfig,
    on_progress: Callable[[int, float, float], None] | None = None,
    wall_clock: tuple[Callable[[], int], Callable[[float], None]] = (time.monotonic_ns, time.sleep),
) -> list[EpisodeResult]:
    """Record ``config.episode_count`` episodes into the session at ``out`` (created or appended to).

    ``on_progress(episode, t_s, max_duration_s)`` is called every 0.25 s of simulated time, once the data before
    ``t_s`` has been handed to the writer.
    The session is locked for the whole run (another recorder or ``recover`` is refused).
    Raises DiskFullError when the disk fills; the in-flight episode is left for ``magvla recover``.
    ``wall_clock`` = (now_ns, sleep) paces ``config.realtime`` recordings (a test injects a fake one).
    """
    with Session.open(out, backend="sim", owner="magvla record") as session:
        if not config.allow_duplicates:
            check_new_seeds(session, config)
        results = []
        for k in range(config.episode_count):
            faults = [f for f in config.faults if f.episode == k]
            results.append(_record_episode(session, config, config.seed + k, k, faults, on_progress, wall_clock))
        return results


class DuplicateEpisodeError(BadInput):
    """A simulated episode that would repeat one the session already holds (same task, seed and operator)."""


def check_new_seeds(session: Session, config: SimRecordConfig) -> None:
    """Refuse a run whose episodes repeat kept ones of the session: the simulator is deterministic, so the same
    task, seed and operator record the same episode again (which could land in train and in test).

    Finished episodes count unless rejected; an aborted or rejected one may be recorded again with its seed.
    """
    curation = Curation.load(session.root)
    kept: dict[tuple[str, int, str], int] = {}
    for e in session.episodes:
        if e.status in FINISHED and e.seed is not None and not curation.state(e.index).rejected:
            operator = e.operator if e.operator is not None else _recorded_operator(session, e)
            kept.setdefault((e.task, e.seed, operator), e.index)
    used = {e.seed for e in session.episodes if e.seed is not None}
    for k in range(config.episode_count):
        seed = config.seed + k
        operator = f"{config.operator_name}:{style_for(seed, config.style).name}"
        earlier = kept.get((config.task, seed, operator))
        if earlier is not None:
            free = max(used) + 1
            raise DuplicateEpisodeError(
                f"{session.root}: task {config.task}, seed {seed}, operator {operator} would repeat episode "
                f"{earlier} (the simulator is deterministic); record from --seed {free} (the first seed above "
                f"those used), or reject episode {earlier} first (magvla episodes reject)"
            )


def _recorded_operator(session: Session, entry: EpisodeEntry) -> str:
    """The operator of an episode recorded before the manifest kept it (read from the file's metadata)."""
    try:
        return str(read_episode(session.path_of(entry), with_frames=False).meta.get("operator"))
    except (RawEpisodeError, OSError):
        return "?"


class _NoKeys:
    """The terminal of an unattended recording: the scripted operator's button starts and ends the episode."""

    def poll(self) -> None:
        return None


class _FaultyCamera:
    """The simulated microscope with the episode's camera faults: no frame during a stall (those frames are lost,
    as a camera's), the cargo hidden during an occlusion."""

    def __init__(self, camera: Any, sim: Any, faults: list[FaultPlan]) -> None:
        self.camera, self.sim, self.faults = camera, sim, faults
        self.name, self.fps = camera.name, camera.fps

    def due(self) -> bool:
        while self.camera.due() and _fault_active(self.faults, "camera_stall", self.sim.rig.t_s):
            self.camera.skip()
        return bool(self.camera.due())

    def read(self) -> CameraFrame:
        frame = self.camera.read()
        if _fault_active(self.faults, "occlusion", self.sim.rig.t_s):
            frame = dataclasses.replace(frame, image=_occluded(frame.image, self.sim.rig))
        return frame

    def close(self) -> None:
        self.camera.close()


def _record_episode(
    session: Session,
    config: SimRecordConfig,
    seed: int,
    k: int,
    faults: list[FaultPlan],
    on_progress: Callable[[int, float, float], None] | None,
    wall_clock: tuple[Callable[[], int], Callable[[float], None]],
) -> EpisodeResult:
    rig_config = dataclasses.replace(simulated_rig_config(config.task), simulator=config.simulator(seed))
    clock = SteppedClock(*wall_clock) if config.realtime else SimulatedClock()
    episode_cfg = dataclasses.replace(config, episodes=1)  # the loop records this one episode
    with HardwareRig(rig_config, clock=clock) as rig:
        sim = rig.simulator
        assert sim is not None  # every part is the simulator's
        rig.camera = _FaultyCamera(rig.camera, sim, faults)
        sim.before_step.append(_fault_injector(session, sim, faults, k, on_progress, config.max_duration_s))
        switch_interval = sys.getswitchinterval()
        if config.realtime:  # hand the GIL back to the loop quickly when the writer thread holds it
            sys.setswitchinterval(0.0005)
        episodes: list[RecordedEpisode] = []
        try:
            record_episodes(session, rig, episode_cfg, _NoKeys(), episodes=episodes)
        except DeviceLostError:  # the episode is kept, aborted; the session goes on with the next layout
            pass
        finally:
            sys.setswitchinterval(switch_interval)
    [episode] = episodes
    assert episode.entry is not None
    return EpisodeResult(episode.entry, lag_stats_ms(episode.sink.frame_lag_s), episode.dropped_ticks)


def _fault_injector(
    session: Session,
    sim: Any,
    faults: list[FaultPlan],
    k: int,
    on_progress: Callable[[int, float, float], None] | None,
    max_duration_s: float,
) -> Callable[[Any], None]:
    """Before each physics step: the episode's device and cargo faults, the full disk, and the progress."""
    state: dict[str, Any] = {"stuck_at": None}
    disk_full_at = next((f.at_s for f in faults if f.kind == "disk_full"), None)

    def before_step(rig: Any) -> None:
        t = rig.t_s
        for f in faults:
            if f.kind in ("manipulator_lost", "haptic_lost") and t >= f.at_s:
                (rig.manipulators if f.kind == "manipulator_lost" else rig.haptics)[f.arm].lose()
        if disk_full_at is not None and t >= disk_full_at:
            raise DiskFullError(errno.ENOSPC, "disk full (injected)", str(session.root))
        state["stuck_at"] = _move_cargo(rig, faults, t, state["stuck_at"])
        if on_progress is not None and rig.steps % 60 == 0 and rig.steps > 0:  # the ticks before t are logged
            on_progress(k, t, max_duration_s)

    return before_step
