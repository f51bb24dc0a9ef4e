"""What a build writes beside the splits: split.json, the dataset card (README.md) and meta/magvla.json, and the
summary the command prints."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

from magvla_data import __version__
from magvla_data.contract import (
    ACTION_KEY,
    ACTION_NAMES,
    HISTORY_ONLY_KEY,
    SPLIT_FILE,
    STATE_KEY,
    STATE_NAMES,
)
from magvla_data.dataset.config import BuildConfig
from magvla_data.dataset.hub import front_matter
from magvla_data.dataset.split import SPLITS
from magvla_data.prompts import PROMPTS

if TYPE_CHECKING:
    from magvla_data.dataset.collect import SourceEpisode

    pass


def write_side_files(
    root: Path,
    plan: dict[str, list[tuple[SourceEpisode, str]]],
    config: BuildConfig,
    notes: list[str],
    dropped: list[dict[str, str]],
    left_out: list[dict[str, str]],
    frame_shape: tuple[int, int, int],
) -> dict[str, Any]:
    """split.json (the summary and each episode's split, index, prompt and origin), each split's meta/magvla.json
    (units, software version) and the dataset card README.md under ``root``; returns the summary."""
    mapping = {}
    for split, episodes in plan.items():
        for i, (source, prompt) in enumerate(episodes):
            mapping[source.key] = {
                "split": split,
                "episode_index": i,
                "task": source.task,
                "prompt": prompt,
                "frames": int(len(source.data.phase)),
                "history_rows": int(source.data.history_rows),
                "labels": source.labels_source,
                "trim": list(source.trim) if source.trim else None,
                "content_hash": source.content_hash,
                "intervention": source.intervention,
            }
    counts = {s: len(plan[s]) for s in SPLITS}
    frames = {s: int(sum(len(src.data.phase) for src, _ in plan[s])) for s in SPLITS}
    history_rows = {s: int(sum(src.data.history_rows for src, _ in plan[s])) for s in SPLITS}
    tasks = {s: dict(sorted(Counter(src.task for src, _ in plan[s]).items())) for s in SPLITS}
    summary = {
        "episodes": counts,
        "frames": frames,
        "history_rows": history_rows,
        "history_s": config.history_s,
        "tasks": tasks,
        "ratio": list(config.ratio),
        "seed": config.seed,
        "fps": config.fps,
        "vcodec": config.vcodec,
        "preset": config.preset,
        "gop": config.gop,
        "image_size_px": [frame_shape[1], frame_shape[0]],  # (width, height) of the stored frames
        "notes": notes,
        "dropped": dropped,
        "left_out": left_out,
        "selection": {"episodes": list(config.select), "exclude": list(config.exclude)},
        "duplicates": config.duplicates,
        "holdout_prompts": config.holdout_prompts,
        "interventions": {s: sum(src.intervention for src, _ in plan[s]) for s in SPLITS},
        "train_only": list(config.train_only),
    }
    (root / SPLIT_FILE).write_text(json.dumps({"summary": summary, "episodes": mapping}, indent=1))
    units = {
        STATE_KEY: "ticks (manipulator position, x_left y_left x_right y_right)",
        ACTION_KEY: f"ticks per {1 / config.fps:g} s step (next state - state)",
        "phase": "0 approach, 1 transport",
        "capture_time_s": "s since the episode's start (real capture time)",
        HISTORY_ONLY_KEY: "1: a row before a trimmed episode's kept span, history for the samples after it only",
        "um_per_tick": sorted({float(src.raw.meta.get("um_per_tick", 1.0)) for eps in plan.values() for src, _ in eps}),
        "position_unit": "tick",
    }
    for split in SPLITS:
        (root / split / "meta" / "magvla.json").write_text(
            json.dumps({"software_version": __version__, "units": units, "split": split}, indent=1)
        )
    used_prompts = sorted({p for eps in plan.values() for _, p in eps})
    n_interventions = sum(src.intervention for eps in plan.values() for src, _ in eps)
    height, width, channels = frame_shape
    resized = ", the recorded frames resized (INTER_AREA)" if config.image_width is not None else ""
    lines = [
        front_matter(config.license).rstrip("\n"),
        "# magvla dataset",
        "",
        f"Built by magvla {__version__} from {sum(counts.values())} raw episodes; LeRobot v3 format, "
        f"{config.fps} Hz, video codec {config.vcodec}{f', preset {config.preset}' if config.preset else ''} "
        f"(key frame every {config.gop} frames).",
        "",
        "| split | episodes | frames | tasks |",
        "|---|---|---|---|",
        *[
            f"| {s} | {counts[s]} | {frames[s]} | {', '.join(f'{t}: {n}' for t, n in tasks[s].items())} |"
            for s in SPLITS
        ],
        "",
        f"Split {':'.join(map(str, config.ratio))} by episode, stratified by task, seed {config.seed}; "
        "`split.json` maps every source episode to its split.",
        "",
        *(
            [
                f"Interventions: {n_interventions} episodes of corrections recorded during rollouts (the operator's "
                "part after each takeover), all in train; the split above is drawn over the demonstrations.",
                "",
            ]
            if n_interventions
            else []
        ),
        f"Features: `observation.images.microscope` ({height}x{width}x{channels} video"
        f"{resized}), `observation.state` "
        "(float32, 4: "
        f"{', '.join(STATE_NAMES)}; ticks), `action` (float32, 4: {', '.join(ACTION_NAMES)}; ticks per step), "
        "`phase` (0 approach, 1 transport), `capture_time_s` (real capture time), `history_only` (1 on the rows "
        "before a trimmed episode's kept span: history for the samples after them, not samples; "
        f"{sum(history_rows.values())} rows here, up to {config.history_s:g} s an episode), `task` (the prompt).",
        "",
        f"Prompts used ({len(used_prompts)} of {len(PROMPTS)}):",
        "",
        *[f"- {p}" for p in used_prompts],
        "",
    ]
    if notes:
        lines += ["Notes:", "", *[f"- {n}" for n in notes], ""]
    trims = [(src.key, src.trim) for eps in plan.values() for src, _ in eps if src.trim]
    if trims:
        lines += ["Trimmed (curation; seconds from the episode start):", ""]
        lines += [f"- {k}: kept {a:g}-{b:g} s" for k, (a, b) in sorted(trims)] + [""]
    if left_out:
        lines += ["Left out, and why:", "", *[f"- {d['episode']}: {d['reason']}" for d in left_out], ""]
    (root / "README.md").write_text("\n".join(lines))
    return summary
