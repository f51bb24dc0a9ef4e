"""What goes into a build: every usable episode of the sessions given, read, checked, cut to its kept span, hashed,
labelled and resampled to the 10 Hz grid (``collect``); curation decisions, ``--episodes`` / ``--exclude`` and
duplicates by content honoured, and everything left out listed with its reason.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from magvla_data.dataset.config import BuildConfig, DatasetBuildError
from magvla_data.dataset.resample import EpisodeDataError, Resampled, resample
from magvla_data.dataset.write import import_the_writer
from magvla_data.jpeg import jpeg_shape
from magvla_data.labels import read_sidecar
from magvla_data.pool import process_pool
from magvla_data.prompts import held_out_prompts
from magvla_data.record.curation import Curation, CurationError, content_hash, with_history
from magvla_data.record.reader import DamagedEpisodeError, RawEpisode, read_checked
from magvla_data.record.session import Session, SessionError

if TYPE_CHECKING:
    pass


@dataclass
class SourceEpisode:
    key: str  # "<session folder name>/episode_000003"
    path: Path
    task: str
    raw: RawEpisode  # the kept span of the recording (curation trim); JPEG bytes only for the frames ``data`` uses
    data: Resampled
    labels_source: str
    content_hash: str = ""  # of the whole recording (curation.content_hash)
    trim: tuple[float, float] | None = None
    intervention: bool = False  # a correction recorded during a rollout
    train_only: bool = False  # goes to train, outside the split (interventions, --train-only sessions)
    frame_shape: tuple[int, int, int] = (0, 0, 3)  # (H, W, 3) of the recorded frames, from the first one


def parse_episode_specs(specs: tuple[str, ...], raw_paths: list[Path], option: str) -> dict[int, set[int]]:
    """``SESSION:RANGES`` specs -> {index into raw_paths: episode indices}; SESSION is a path given or its name."""
    out: dict[int, set[int]] = {}
    for spec in specs:
        where, sep, ranges = spec.rpartition(":")
        if not sep or not where:
            raise DatasetBuildError(f"{option} {spec!r}: expected SESSION:EPISODES, e.g. RAW:0-3,7")
        session = session_index(where, raw_paths, f"{option} {spec!r}")
        indices: set[int] = set()
        for part in ranges.split(","):
            lo, dash, hi = part.strip().partition("-")
            try:
                a, b = int(lo), int(hi) if dash else int(lo)
            except ValueError:
                raise DatasetBuildError(f"{option} {spec!r}: {part!r} is not an episode index or range") from None
            if a < 0 or b < a:
                raise DatasetBuildError(f"{option} {spec!r}: {part!r} is not an increasing range of indices")
            indices |= set(range(a, b + 1))
        out.setdefault(session, set()).update(indices)
    return out


def session_index(where: str, raw_paths: list[Path], option: str) -> int:
    """The index into ``raw_paths`` of the session named ``where`` (a path given, or its folder name)."""
    matches = [
        i
        for i, p in enumerate(raw_paths)
        if where in (str(p), str(p).rstrip("/"), Path(p).name) or Path(where).resolve() == Path(p).resolve()
    ]
    if len(matches) != 1:
        given = ", ".join(map(str, raw_paths))
        what = "matches none" if not matches else "matches more than one"
        raise DatasetBuildError(f"{option}: {where!r} {what} of the sessions given ({given})")
    return matches[0]


def collect(
    raw_paths: list[Path],
    config: BuildConfig,
    dropped: list[dict[str, str]] | None = None,
    left_out: list[dict[str, str]] | None = None,
) -> tuple[list[SourceEpisode], list[str]]:
    """Read, validate and resample every usable episode; returns them and notes on what was skipped.

    Curation decisions are honoured: rejected episodes are left out, trimmed ones cut to their kept span.
    ``config.select`` / ``config.exclude`` choose episodes explicitly. Everything left out is appended to
    ``left_out`` with the reason. A damaged episode (integrity check, frame count against the manifest,
    undecodable frames, a missing file) refuses the build, or with ``config.skip_damaged`` is left out and
    appended to ``dropped`` too. Episodes with the same recording are refused, dropped or kept together
    (``config.duplicates``).
    """
    sources: list[SourceEpisode] = []
    notes: list[str] = []
    keys: set[str] = set()
    dropped = dropped if dropped is not None else []
    left_out = left_out if left_out is not None else []
    allowed = ("complete",) + ("recovered",) * config.include_recovered + ("timeout",) * config.include_timeout
    reads: list[tuple[int, int, str, Path, Any, tuple[float, float] | None]] = []  # episodes to read, in order
    leaving: list[tuple[tuple[int, int], dict[str, str]]] = []  # (session, episode) -> left out, in that order

    def leave_out(key: str, reason: str, where: tuple[int, int]) -> None:
        leaving.append((where, {"episode": key, "reason": reason}))

    selected = parse_episode_specs(config.select, raw_paths, "--episodes")
    excluded = parse_episode_specs(config.exclude, raw_paths, "--exclude")
    train_only = {session_index(w, raw_paths, "--train-only") for w in config.train_only}
    for n, root in enumerate(raw_paths):
        try:
            session = Session.open(Path(root), create=False)
            curation = Curation.load(session.root)
        except (SessionError, CurationError) as exc:
            raise DatasetBuildError(str(exc)) from None
        known = {e.index for e in session.episodes}
        for option, spec in (("--episodes", selected), ("--exclude", excluded)):
            missing = sorted(spec.get(n, set()) - known)
            if missing:
                raise DatasetBuildError(f"{option}: {root} has no episode {missing[0]} (it has {sorted(known)})")

        for entry in session.episodes:
            key = f"{Path(root).resolve().name}/{Path(entry.file).stem}"
            if key in keys:
                raise DatasetBuildError(f"{key}: given twice (two sessions with the same folder name?)")
            keys.add(key)
            state = curation.state(entry.index)
            if n in selected and entry.index not in selected[n]:
                leave_out(key, "not selected (--episodes)", (n, entry.index))
                continue
            if entry.index in excluded.get(n, set()):
                leave_out(key, "excluded (--exclude)", (n, entry.index))
                continue
            if entry.status == "recording" and session.live_owner:
                notes.append(f"{key}: skipped (being recorded by {session.live_owner})")
                leave_out(key, f"being recorded by {session.live_owner}", (n, entry.index))
                continue
            if entry.status not in allowed:
                why = f"{entry.status}{': ' + entry.reason if entry.reason else ''}"
                notes.append(f"{key}: skipped ({why})")
                leave_out(key, why, (n, entry.index))
                continue
            if state.rejected:
                leave_out(key, f"rejected: {state.reason} ({state.decided_at})", (n, entry.index))
                continue
            reads.append((n, entry.index, key, session.path_of(entry), entry, state.trim))
    if config.holdout_prompts:  # a count that a task of these sessions cannot spare: refused before any reading
        for task in sorted({entry.task for *_, entry, _ in reads}):
            held_out_prompts(task, config.holdout_prompts, config.seed)
    for (n, index, key, path, entry, trim), result in zip(reads, _read_all(reads, config), strict=True):
        if isinstance(result, DamagedEpisodeError):
            if not config.skip_damaged:
                raise DatasetBuildError(f"{result}; pass --skip-damaged to build without it") from None
            dropped.append({"episode": key, "reason": str(result).removeprefix(f"{path}: ")})
            leave_out(key, str(result).removeprefix(f"{path}: "), (n, index))
            continue
        if isinstance(result, EpisodeDataError):  # names the episode itself
            raise DatasetBuildError(str(result)) from None
        if isinstance(result, ValueError):
            raise DatasetBuildError(f"{key}: {result}") from None
        data = result.data
        if data.gaps:
            notes.append(f"{key}: {data.gaps} video gap(s) bridged with the nearest frame (--allow-gaps)")
        source = SourceEpisode(key, path, entry.task, result.raw, data, result.labels.get("source", "auto"))
        source.content_hash, source.trim = result.content_hash, trim
        source.intervention = bool(result.raw.meta.get("intervention", False))
        source.train_only = source.intervention or n in train_only
        source.frame_shape = result.frame_shape
        sources.append(source)
    left_out.extend(item for _, item in sorted(leaving, key=lambda pair: pair[0]))
    sources = _handle_duplicates(sources, config.duplicates, left_out)
    _check_one_shape(sources)
    if len(sources) < 3:
        raise DatasetBuildError(
            f"{len(sources)} usable episode(s) in {', '.join(map(str, raw_paths))}; train, val and test need at least 3"
        )
    return sources, notes


def _check_one_shape(sources: list[SourceEpisode]) -> None:
    """One dataset holds one video shape: an episode recorded in another camera mode is named."""
    if not sources:
        return
    first = sources[0]
    for source in sources[1:]:
        if source.frame_shape != first.frame_shape:
            (h, w, _), (h0, w0, _) = source.frame_shape, first.frame_shape
            raise DatasetBuildError(
                f"{source.key}: frames of {w}x{h} px, but {first.key}'s are {w0}x{h0} (one dataset, one camera "
                "mode: build them separately, or leave one out with --exclude)"
            )


@dataclass(frozen=True)
class _Read:
    """What a worker hands back for one episode (see ``_read_one``)."""

    raw: RawEpisode
    labels: dict[str, Any]
    content_hash: str
    data: Resampled
    frame_shape: tuple[int, int, int]


def _read_one(
    path: Path, frames: int, status: str, trim: tuple[float, float] | None, key: str, config: BuildConfig
) -> _Read | Exception:
    """One episode read and checked, cut to its kept span, hashed, labelled and resampled (a worker's job); the
    damage or bad input as the exception object, so that the caller reports it in episode order.

    Only the JPEGs the grid uses keep their bytes (a third of a 30 Hz recording at 10 Hz; the others become
    ``b""``): the episode crosses a process boundary, and the rest would be pickled, copied and held for nothing.
    """
    try:
        recorded = read_checked(path, frames, status)
        digest = content_hash(recorded)
        # the frames within the tolerance of the oldest grid step too (jitter would lose that step otherwise)
        raw, history = with_history(recorded, trim, config.history_s + config.tolerance_s * (config.history_s > 0))
        labels = read_sidecar(path, frames=len(raw.frames) - history, trim=trim)
        data = resample(
            raw, labels["labels"], key, config.fps, config.tolerance_s, config.allow_gaps, history_frames=history
        )
    except (DamagedEpisodeError, ValueError) as exc:  # EpisodeDataError is a ValueError
        return exc
    shape = jpeg_shape(raw.frames[history].jpeg)  # whole frames: read_checked decoded them
    used = set(data.frame_indices.tolist())
    raw.frames = [f if i in used else replace(f, jpeg=b"") for i, f in enumerate(raw.frames)]
    return _Read(raw, labels, digest, data, shape)


def _read_all(
    reads: list[tuple[int, int, str, Path, Any, tuple[float, float] | None]], config: BuildConfig
) -> list[Any]:
    """``_read_one`` for every episode, in order, over both cores from 4 episodes on (reading, the integrity
    check and the hash are pure Python, the build's serial part).

    While the workers read, this process imports LeRobot for the writing that follows (seconds of one core, which
    otherwise ran alone after the reading, the other core idle); nothing is written before every read is back.
    """
    jobs = [(path, entry.frames, entry.status, trim, key, config) for _, _, key, path, entry, trim in reads]
    workers = min(2, os.cpu_count() or 1) if len(jobs) >= 4 else 1  # a worker takes ~1 s to start
    if workers == 1:
        return [_read_one(*job) for job in jobs]
    with process_pool(workers) as pool:
        results = pool.map(_read_one, *zip(*jobs, strict=True))  # submitted now, handed back in order
        import_the_writer()
        return list(results)


def _handle_duplicates(sources: list[SourceEpisode], mode: str, left_out: list[dict[str, str]]) -> list[SourceEpisode]:
    first: dict[str, SourceEpisode] = {}
    kept = []
    for source in sources:
        original = first.setdefault(source.content_hash, source)
        if original is source:
            kept.append(source)
        elif mode == "refuse":
            raise DatasetBuildError(
                f"{source.key}: the same recording as {original.key} (content hash {source.content_hash[:12]}); "
                "it could land in train and in test. Reject one (magvla episodes reject), or pass --duplicates "
                "drop (keep the first) or --duplicates keep (both, in one split)"
            )
        elif mode == "drop":
            left_out.append({"episode": source.key, "reason": f"duplicate of {original.key} (--duplicates drop)"})
        else:
            kept.append(source)
    return kept
