"""``magvla report``: a session QA report, markdown plus one PNG strip per episode, flagged episodes first.

    QA/
      README.md            summary, then one section per episode (flagged first: why, then the strip)
      report.json          the rows of ``magvla episodes --json`` and the flags
      episodes/<session>__episode_NNNNNN.png
                           [first frame with both arms' paths] [phase timeline] [speed profile]

The arms' paths are drawn on the first frame where the rig config says where a manipulator tick lands in the image
(the simulator's mount origins, tick size and pixel size); otherwise they are drawn in ticks beside it.
The report is written to QA.partial and renamed into place: it appears complete or not at all.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from magvla_data.atomic import OutputLock, folder_output
from magvla_data.episodes import episode_rows, flags
from magvla_data.errors import BadInput
from magvla_data.labels import ground_truth_phase
from magvla_data.record.reader import RawEpisode, RawEpisodeError, read_episode
from magvla_data.review.timeline import arm_paths, frame_times_s, label_series, speed_profile

REPORT_MARK = "report.json"


class ReportError(BadInput):
    """An output that cannot be written; the message names the path and the cause."""


STRIP_FRAME_PX = 320  # the first frame is drawn from every k-th pixel, k = its width // this
STRIP_MARGINS = {"left": 0.01, "right": 0.99, "bottom": 0.15, "top": 0.85, "wspace": 0.22}  # a 15 x 3.6 in strip


def _pixel_extent(image: np.ndarray) -> tuple[float, float, float, float]:
    """imshow's extent that puts a subsampled ``image``'s pixels at the full frame's pixel coordinates (the arm
    paths are drawn in those)."""
    height, width = image.shape[:2]
    return (-0.5, width - 0.5, height - 0.5, -0.5)


def _strip(episode: RawEpisode, row: dict[str, Any], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 3.6), gridspec_kw={"width_ratios": [1.3, 1, 1]})
    title = f"{row['key']}  task {row['task']}  {row['status']}"
    fig.suptitle(title + (f"  ({'; '.join(flags(row))})" if flags(row) else ""), fontsize=9)
    # 1. first frame with both arms' paths
    ax = axes[0]
    paths, in_pixels = arm_paths(episode)
    colours = {"left": "tab:cyan", "right": "tab:orange"}
    if episode.frames:
        try:
            image = episode.frames[0].decode()
            step = max(1, image.shape[1] // STRIP_FRAME_PX)  # the panel is ~350 px wide: drawn from a quarter
            ax.imshow(image[::step, ::step], cmap="gray" if image.ndim == 2 else None, extent=_pixel_extent(image))
        except RawEpisodeError:
            ax.text(0.5, 0.5, "first frame does not decode", transform=ax.transAxes, ha="center")
    for arm, (_, pts) in paths.items():
        ax.plot(pts[:, 0], pts[:, 1], color=colours[arm], lw=1.2, label=f"{arm} arm")
        ax.plot(*pts[0], "o", color=colours[arm], ms=4)
    if not in_pixels:
        ax.set_title("arm paths (ticks; no tick-to-pixel calibration)", fontsize=8)
    else:
        ax.set_title("first frame, arm paths (magnet positions)", fontsize=8)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right")
    ax.set_xticks([])
    ax.set_yticks([])
    # 2. phase timeline
    ax = axes[1]
    frame_s = frame_times_s(episode)
    trim = tuple(row["trim"]) if row.get("trim") else None
    labels = label_series(episode, trim)  # type: ignore[arg-type]
    if labels is not None:
        ax.step(labels["t_s"], labels["phase"], where="post", color="tab:blue", label="label")
    gt = ground_truth_phase(episode) if episode.frames else None
    if gt is not None:
        ax.step(frame_s, gt * 0.96 + 0.02, where="post", color="tab:green", ls="--", label="simulator")
    if row.get("trim"):
        ax.axvspan(*row["trim"], color="0.9", zorder=0, label="kept span")
    if row.get("switch_time_s") is not None:
        ax.axvline(row["switch_time_s"], color="tab:red", lw=0.8)
    ax.set_yticks([0, 1], ["approach", "transport"])
    ax.set_xlabel("time (s)")
    ax.set_title(f"phase (label confidence {row.get('label_confidence')})", fontsize=8)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="center right")
    # 3. speed profile
    ax = axes[2]
    for arm, (t, v) in speed_profile(episode).items():
        ax.plot(t, v, color=colours[arm], lw=1, label=arm)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (um/s)")
    ax.set_title("manipulator speed", fontsize=8)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.subplots_adjust(**STRIP_MARGINS)  # fixed: tight_layout drew the whole figure once more to measure it
    fig.savefig(png, dpi=80)
    plt.close(fig)


def write_report(
    roots: list[Path], out: Path, overwrite: bool = False, on_episode: Callable[[], None] | None = None
) -> dict[str, Any]:
    """Write the QA report of the sessions at ``roots`` to ``out``; returns its summary."""
    out = Path(out)
    if not out.exists() and not out.parent.is_dir():
        raise ReportError(f"{out.parent}: directory does not exist")
    with OutputLock(out, "magvla report"):  # one writer: a second report into OUT is refused, naming this one
        if out.exists() and not (overwrite and (out / REPORT_MARK).is_file()):
            why = "pass --overwrite to replace it" if (out / REPORT_MARK).is_file() else "not a magvla report"
            raise ReportError(f"{out}: already exists ({why})")
        return _write_locked(roots, out, overwrite, on_episode)


def _write_locked(
    roots: list[Path], out: Path, overwrite: bool, on_episode: Callable[[], None] | None
) -> dict[str, Any]:
    rows = episode_rows(roots)
    for row in rows:
        row["flags"] = flags(row)
    ordered = sorted(rows, key=lambda r: (not r["flags"], r["key"]))
    used: set[str] = set()
    with folder_output(out, replace=overwrite) as partial:
        (partial / "episodes").mkdir()
        for row in ordered:
            row["png"] = None
            path = Path(row["file"])
            if path.is_file() and row["recorded_status"] != "recording":
                try:
                    episode = read_episode(path)
                except RawEpisodeError:
                    episode = None
                if episode is not None:
                    png = Path("episodes") / _unique(row["key"].replace("/", "__"), used)
                    _strip(episode, row, partial / png)
                    row["png"] = str(png)
            if on_episode:
                on_episode()
        summary = {
            "sessions": [str(r) for r in roots],
            "episodes": len(rows),
            "flagged": [r["key"] for r in ordered if r["flags"]],
            "rows": ordered,
        }
        (partial / REPORT_MARK).write_text(json.dumps(summary, indent=1))
        (partial / "README.md").write_text(_markdown(summary))
    return {k: v for k, v in summary.items() if k != "rows"} | {"out": str(out)}


def _unique(stem: str, used: set[str]) -> str:
    """``stem.png``, or ``stem-2.png``, ... when two sessions' folders share a name (their keys are alike)."""
    name, n = f"{stem}.png", 1
    while name in used:
        n += 1
        name = f"{stem}-{n}.png"
    used.add(name)
    return name


def _markdown(summary: dict[str, Any]) -> str:
    rows = summary["rows"]
    lines = [
        "# Session QA report",
        "",
        f"Sessions: {', '.join(summary['sessions'])}. {summary['episodes']} episodes, "
        f"{len(summary['flagged'])} flagged (listed first).",
        "",
        "| episode | task | status | frames | s | label conf. | switch s | flags |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        conf = "" if r.get("label_confidence") is None else f"{r['label_confidence']:.2f}"
        switch = "" if r.get("switch_time_s") is None else f"{r['switch_time_s']:.2f}"
        lines.append(
            f"| {r['key']} | {r['task']} | {r['status']} | {r['frames']} | {r['duration_s']:.1f} | {conf} | "
            f"{switch} | {'; '.join(r['flags'])} |"
        )
    lines.append("")
    for r in rows:
        lines += [f"## {r['key']}", ""]
        if r["flags"]:
            lines += [f"- {f}" for f in r["flags"]] + [""]
        if r.get("png"):
            lines += [f"![{r['key']}]({r['png']})", ""]
        else:
            lines += ["(no strip: the file cannot be read)", ""]
    return "\n".join(lines)
