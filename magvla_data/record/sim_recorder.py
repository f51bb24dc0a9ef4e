"""``magvla record --backend sim``: unattended recording of the scripted operator on the simulated rig.

Per episode (seed = session seed + episode index):

    EpisodeRunner.advance()            one physics step (operator + teleop loop on control ticks)
      ├─ control tick  -> /haptic/{left,right}, /command/{left,right}
      ├─ new manipulator report (25 ms) -> /manipulator/{left,right}
      ├─ every step    -> /sim/ground_truth
      └─ frame due (30 Hz) -> /microscope/image (JPEG)

On the simulated clock the session runs faster than real time and the files are deterministic; with
``realtime=True`` the loop is paced to the wall clock, host times come from ``time.monotonic_ns()`` (the master
clock of a real rig) and the writer runs on its own thread, exactly as with hardware.

Faults (``FaultPlan``) are injected at a time of one episode: a lost manipulator or haptic device (all motion stops,
the episode is kept and marked aborted), a camera stall (marked when longer than 0.5 s), an occlusion of the cargo,
a cargo that drifts or sticks (episodes whose labels come out wrong, to measure the labeller's flags) or a full
disk (the session ends with a clear error; earlier episodes are untouched).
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

from magvla_data.contract import STALL_S
from magvla_data.errors import BadInput, ConfigError
from magvla_data.force import cap
from magvla_data.record.curation import Curation
from magvla_data.record.episode import EpisodeOrigin, RecordConfig, RecordingEpisode
from magvla_data.record.reader import RawEpisodeError, read_episode
from magvla_data.record.session import FINISHED, EpisodeEntry, Session
from magvla_data.record.sink import lag_stats_ms
from magvla_data.record.streams import StreamLogger, ground_truth
from magvla_data.record.writer import DiskFullError
from magvla_data.rig.interfaces import DeviceLostError
from magvla_data.sim.episode import EpisodeRunner
from magvla_data.sim.operator import style_for
from magvla_data.sim.rig import SimRigConfig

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
    colour = tuple(int(c) for c in out.reshape(-1, out.shape[-1]).mean(axis=0))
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
        if not math.isfinite(self.force_cue_n_per_un) or self.force_cue_n_per_un < 0:
            raise ConfigError(f"--force-cue must be a finite number >= 0, got {self.force_cue_n_per_un!r}")
        if not math.isfinite(self.hold_s) or self.hold_s < 0:
            raise ConfigError(f"hold_s must be a finite number >= 0, got {self.hold_s!r}")
        if self.style is not None:
            style_for(0, self.style)  # unknown styles are refused before anything is created

    @property
    def episode_count(self) -> int:
        """The episodes this recording makes: ``episodes``, or one."""
        return self.episodes if self.episodes is not None else 1


@dataclass
class EpisodeResult:
    entry: EpisodeEntry
    frame_lag_ms: dict[str, float]
    loop_overruns: int


class _Clock:
    """Master clock: the simulated clock, or the wall clock that the simulation is paced to.

    ``now_ns`` and ``sleep`` are the wall clock's (``time.monotonic_ns``, ``time.sleep``); a test injects its own.
    """

    def __init__(
        self,
        runner: EpisodeRunner,
        realtime: bool,
        now_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.runner = runner
        self.realtime = realtime
        self.now_ns, self.sleep = now_ns, sleep
        self.t0_ns = now_ns()
        self.overruns = 0

    def restart(self) -> None:
        """Start pacing now (after the set-up work of the episode)."""
        self.t0_ns = self.now_ns() - self.runner.rig.clock.now_ns

    def host_ns(self) -> int:
        return self.now_ns() if self.realtime else self.runner.rig.clock.now_ns

    def start_ns(self) -> int:
        return self.t0_ns if self.realtime else 0

    def pace(self) -> None:
        """Wait until the wall clock reaches the current simulated time.

        A loop that fell behind by more than ``_MAX_LAG_NS`` does not race to catch up (that would deliver frames
        faster than a camera can): like a real rig it loses that time, re-anchors and carries on at 30 Hz.
        """
        if not self.realtime:
            return
        target = self.t0_ns + self.runner.rig.clock.now_ns
        lag = target - self.now_ns()
        if lag < -self._MAX_LAG_NS:
            self.overruns += 1
            self.t0_ns -= lag
            return
        if lag > 200_000:
            self.sleep((lag - 100_000) / 1e9)  # sleep coarse, spin the last 0.1 ms
        while self.now_ns() < target:
            pass

    _MAX_LAG_NS = 5_000_000


def record_sim_session(
    out: Path,
    config: SimRecordConfig,
    on_progress: Callable[[int, float, float], None] | None = None,
    wall_clock: tuple[Callable[[], int], Callable[[float], None]] = (time.monotonic_ns, time.sleep),
) -> list[EpisodeResult]:
    """Record ``config.episode_count`` episodes into the session at ``out`` (created or appended to).

    ``on_progress(episode, t_s, max_duration_s)`` is called every 0.25 s of simulated time, after the data up to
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


def _record_episode(
    session: Session,
    config: SimRecordConfig,
    seed: int,
    k: int,
    faults: list[FaultPlan],
    on_progress: Callable[[int, float, float], None] | None,
    wall_clock: tuple[Callable[[], int], Callable[[float], None]],
) -> EpisodeResult:
    rig_config = SimRigConfig(task=config.task, seed=seed)
    style = style_for(seed, config.style)
    runner = EpisodeRunner(rig_config, style, config.max_duration_s, config.hold_s)
    rig = runner.rig
    clock = _Clock(runner, config.realtime, *wall_clock)
    disk_full_at = next((f.at_s for f in faults if f.kind == "disk_full"), None)
    streams = StreamLogger(rig.manipulators, rig.haptics, restamp=True)
    cue_n_per_un = config.force_cue_n_per_un

    stall_from: float | None = None
    stuck_at: Any = None  # where a cargo stick holds the cargo
    status, reason = "complete", None
    if config.realtime:
        _ = rig.renderer  # draw the static scene before the clock starts
        clock.restart()
    origin = EpisodeOrigin.simulated(
        rig_config, f"{config.operator_name}:{style.name}", clock.host_ns(), config.realtime, -clock.start_ns()
    )
    episode = RecordingEpisode(
        session,
        origin,
        clock.host_ns(),
        seed=seed,
        jpeg_quality=config.jpeg_quality,
        threaded=config.realtime,
        with_ground_truth=True,
        start_detail={"seed": seed, "style": style.name},
    )
    sink = episode.sink
    if config.realtime:
        clock.restart()  # pace from here: the set-up work of the episode is done
    switch_interval = sys.getswitchinterval()
    if config.realtime:  # hand the GIL back to the capture loop quickly when the writer thread holds it
        sys.setswitchinterval(0.0005)
    try:
        while not runner.done:
            t = rig.t_s
            for f in faults:
                if f.kind in ("manipulator_lost", "haptic_lost") and t >= f.at_s:
                    (rig.manipulators if f.kind == "manipulator_lost" else rig.haptics)[f.arm].lose()
            if disk_full_at is not None and t >= disk_full_at:
                raise DiskFullError(errno.ENOSPC, "disk full (injected)", str(episode.writer.path))
            stuck_at = _move_cargo(rig, faults, t, stuck_at)
            tick = runner.advance()
            clock.pace()  # wait until the wall clock reaches the time just simulated; then stamp it
            host = clock.host_ns()
            if tick is not None:
                cues = [
                    _force_cue(rig, arm, tick.haptic[arm].position_mm, tick.commands[arm].engaged, cue_n_per_un)
                    for arm in (0, 1)
                ]
                streams.teleop(sink, tick, host, cues)
            streams.reports(sink, host)
            ground_truth(sink, rig, host)
            if rig.frame_due:
                stalled = _fault_active(faults, "camera_stall", rig.t_s)
                if stalled:
                    stall_from = rig.t_s if stall_from is None else stall_from
                else:
                    if stall_from is not None:
                        gap = rig.t_s - stall_from
                        if gap > STALL_S:
                            episode.camera_stalls += 1
                            sink.event(host, "camera_stall", duration_s=round(gap, 3), from_s=round(stall_from, 3))
                        stall_from = None
                    frame = rig.camera.read()
                    if _fault_active(faults, "occlusion", rig.t_s):
                        frame = dataclasses.replace(frame, image=_occluded(frame.image, rig))
                    sink.frame(dataclasses.replace(frame, host_ns=host))
            if on_progress is not None and rig.steps % 60 == 0:
                on_progress(k, rig.t_s, config.max_duration_s)
    except DeviceLostError as exc:
        rig.teleop.stop_all()
        status, reason = "aborted", str(exc)
        episode.abort(clock.host_ns(), reason)
    except DiskFullError:
        episode.abandon()
        episode.mark_disk_full()
        raise
    except BaseException:
        episode.abandon()  # the file stays 'recording'; the next open recovers it
        raise
    finally:
        sys.setswitchinterval(switch_interval)
    summary = runner.summary(episode.frames).to_dict()
    if status == "complete" and not summary["transport_success"]:
        status, reason = (
            "timeout",
            f"--max-duration {config.max_duration_s:g} s reached before the cargo reached the goal",
        )
    # paced to the wall clock, the episode lasts as long as its file spans (a stopped recorder included)
    duration_s = None if config.realtime else rig.t_s
    entry = episode.finish(status, reason, clock.host_ns(), duration_s=duration_s, summary=summary)
    return EpisodeResult(entry, lag_stats_ms(sink.frame_lag_s), clock.overruns)


def _force_cue(rig: Any, arm: int, hand_mm: Any, engaged: bool, n_per_un: float) -> tuple[Any, Any]:
    """The simulated Touch's force (3,) N and the hand's wall overshoot (3,) mm at this control tick.

    With ``n_per_un`` > 0 the hand feels the magnetic force on the robot (uN), along the hand direction that drives
    the arm that way, while the clutch is held; the simulated device keeps what it was sent.
    """
    mapping = rig.teleop.mappings[arm]
    wall = mapping.wall_overshoot_mm(hand_mm) if engaged else np.zeros(3)
    force = np.zeros(3)
    f_un = np.asarray(rig.world.force_n, dtype=float) * 1e6
    if n_per_un > 0 and engaged and np.linalg.norm(f_un) > 0:
        direction = mapping.config.hand_per_tick @ f_un
        force = cap(
            direction / max(float(np.linalg.norm(direction)), 1e-12) * n_per_un * float(np.linalg.norm(f_un)), 0.5
        )
    set_force = getattr(rig.haptics[arm], "set_force", None)
    if set_force is not None:
        set_force(force)
    return force, wall
