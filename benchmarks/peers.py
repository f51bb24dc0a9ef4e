"""Mag-VLA against LeRobot's own policies (docs/results.md, "Against LeRobot's ACT and Diffusion Policy").

LeRobot's ACT and Diffusion Policy trained with ``lerobot-train`` and Mag-VLA (the ``cpu`` preset) trained with
``magvla train``, on the same magvla dataset, with the same training budget on this machine and several training
seeds each; every run scored by ``lerobot-eval --env.type=magvla`` on the same unseen layouts of each task.

    python benchmarks/peers.py OUT                  # every stage not yet done (each skipped once its output exists)
    python benchmarks/peers.py OUT --table [--json]  # the tables, from OUT/results/*.json only

Stages, in OUT:
    RAW_A/ B/ C/, DS/  the paper-scale simulated sessions (25 episodes a task, seed 0), labelled, built 60:9:6 at
                       --image-width x --image-height (the frames LeRobot's ACT takes as they are) with h264
    results/calibration.json
                       each trainer's start-up and seconds per step here, measured by two short runs; a policy's
                       steps = (budget - start-up) / seconds per step, so every one trains for --budget-s
    runs/NAME_sSEED/   one training run, its wall time in train.json
    results/NAME_sSEED_TASK.json
                       lerobot-eval's per-episode success on layouts 10000 ... 10000 + --layouts - 1 of TASK

The results folder is all the tables need: copy it into another OUT (or pass --results) to go on with more seeds
on another day; the calibration in it is reused, so the seeds of one policy train for the same number of steps.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hw_vs_sim import wilson  # the 95 % Wilson interval of a success rate (benchmarks/ is the script's folder)

BIN = Path(sys.executable).parent
POLICIES = ("magvla", "act", "diffusion")
LABELS = {"magvla": "Mag-VLA (cpu preset)", "act": "LeRobot ACT", "diffusion": "LeRobot Diffusion Policy"}
FIRST_LAYOUT = 10_000  # lerobot-eval's --seed 1000 + the env's seed_offset 9000: magvla rollout's unseen layouts
# What each policy is told beyond LeRobot's defaults, and why: at the dataset's 10 Hz, ACT's chunk of 100 would be
# 10 s of open-loop motion (its paper's 100 steps are 2 s at 50 Hz), so 20 steps with the paper's temporal
# ensembling (one inference a step, as Mag-VLA's executor), and a learning rate of 1e-4 (its default 1e-5 is for
# 100k steps from ImageNet weights); Diffusion Policy with its paper's 10 Hz (Push-T) horizon 16, 2 observations,
# 8 actions a chunk, sampled with 10 DDIM steps (as Mag-VLA's diffusion head), its warm-up a tenth of the run (the
# default 500 steps is longer than a run here), its U-Net half as wide as LeRobot's default (256, 512, 1024: a
# quarter of the FLOPs a denoising step; at the default's ~1.6 s a chunk on one core, its 150 evaluation trials
# would take ~6 h); no pretrained ResNet weights (offline, and Mag-VLA's cpu preset starts from random weights too).
LEROBOT_POLICY_ARGS = {
    "act": [
        "--policy.type=act",
        "--policy.chunk_size=20",
        "--policy.n_action_steps=1",
        "--policy.temporal_ensemble_coeff=0.01",
        "--policy.optimizer_lr=1e-4",
        "--policy.optimizer_lr_backbone=1e-4",
    ],
    "diffusion": [
        "--policy.type=diffusion",
        "--policy.horizon=16",
        "--policy.n_obs_steps=2",
        "--policy.n_action_steps=8",
        "--policy.drop_n_last_frames=7",
        "--policy.noise_scheduler_type=DDIM",
        "--policy.num_inference_steps=10",
        "--policy.down_dims=[256,512,1024]",
    ],
}
BATCH = {"magvla": None, "act": 8, "diffusion": 16}  # None: the preset's (32); LeRobot's ACT 8, Diffusion 16-64


def _subprocess(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> float:
    """Run ``cmd`` with its output in ``log``; its wall time, s. A failure names the command and the log."""
    start = time.perf_counter()
    with log.open("w") as out:
        code = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, check=False).returncode
    if code != 0:
        tail = log.read_text().strip().splitlines()[-5:]
        sys.exit(f"peers.py: {Path(cmd[0]).name} exited {code} (log: {log}):\n  " + "\n  ".join(tail))
    return time.perf_counter() - start


def _run(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> float:
    """How every program is run: ``RUNNER`` (a subprocess; ``main(run=...)`` swaps it, as the suite's toy run does
    to run the same programs' entry points in its own process)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    for folder in ("runs", "calibration", "eval"):  # where the programs put their outputs, which they do not make
        (log.parents[1] / folder).mkdir(exist_ok=True)
    return RUNNER(cmd, log, env)


RUNNER = _subprocess


def _write_json(path: Path, value: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(json.dumps(value, indent=1))
    os.replace(partial, path)  # a stage is done when its file is there, whole


# ---------------------------------------------------------------------------------------------------------- data


def data(args: argparse.Namespace) -> Path:
    """OUT/DS: the session recorded (one session a task, recorded side by side; or --raw), labelled and built at
    the benchmark's frame size."""
    ds = args.dataset or args.out / "DS"
    if (ds / "split.json").exists():
        return ds
    magvla = str(BIN / "magvla")
    raws = [args.raw] if args.raw is not None else [args.out / f"RAW_{task}" for task in "ABC"]
    labelled = args.out / "labelled"  # written once the sessions are recorded and labelled
    if args.raw is None and not labelled.exists():
        from concurrent.futures import ThreadPoolExecutor

        def record(task: str) -> None:
            raw = args.out / f"RAW_{task}"
            if raw.exists():  # an earlier try's: recorded again whole, so that the dataset is always the same
                shutil.rmtree(raw)
            cmd = [magvla, "record", "--backend", "sim", "--task", task, "--episodes", str(args.episodes)]
            _run(
                [*cmd, "--seed", "0", "--out", str(raw), *args.record_args.split()],
                args.out / "logs" / f"record_{task}.log",
            )

        with ThreadPoolExecutor(max_workers=3) as pool:
            list(pool.map(record, "ABC"))
        _run([magvla, "label-phases", *map(str, raws), "--json"], args.out / "logs" / "labels.log")
        labelled.write_text("")
    build = [magvla, "build-dataset", *map(str, raws), "--out", str(ds), "--vcodec", "h264", "--json"]
    size = ["--image-width", str(args.image_width), "--image-height", str(args.image_height)]
    _run([*build, *size, *args.build_args.split()], args.out / "logs" / "build.log")
    return ds


def dataset_digest(ds: Path) -> str:
    """SHA-256 over every split's data and video files (names and bytes): a rebuild of the same session is
    byte-identical (tests/dataset/test_build.py), so results measured on another day share it or are refused."""
    import hashlib

    digest = hashlib.sha256()
    for path in sorted(p for p in ds.rglob("*") if p.is_file() and p.suffix in (".parquet", ".mp4")):
        digest.update(str(path.relative_to(ds)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def same_dataset(ds: Path, args: argparse.Namespace) -> None:
    """The results folder's dataset is this one: its digest is written with the first results, checked after."""
    path = args.results / "dataset.json"
    here = {"digest": dataset_digest(ds), "image_size_px": [args.image_width, args.image_height]}
    if not path.exists():
        _write_json(path, here)
    elif (there := json.loads(path.read_text())) != here:
        sys.exit(
            f"peers.py: {ds} is not the dataset the results in {args.results} were measured on ({there} != {here})"
        )


# ------------------------------------------------------------------------------------------------------ training


def _train_command(policy: str, ds: Path, run: Path, seed: int, steps: int, args: argparse.Namespace) -> list[str]:
    if policy == "magvla":
        batch = ["--batch-size", str(BATCH[policy])] if BATCH[policy] else []
        every = str(steps)  # one validation, at the end: the same share of a run's time at any length
        return [
            str(BIN / "magvla"),
            "train",
            str(ds),
            "--out",
            str(run),
            "--preset",
            args.magvla_preset,
            "--head",
            "act",
            "--seed",
            str(seed),
            "--steps",
            str(steps),
            "--eval-every",
            every,
            "--save-every",
            str(steps),
            *batch,
            "--json",
        ]
    return [
        str(BIN / "lerobot-train"),
        "--dataset.repo_id=magvla/train",
        f"--dataset.root={ds / 'train'}",
        "--dataset.video_backend=pyav",
        *LEROBOT_POLICY_ARGS[policy],
        "--policy.pretrained_backbone_weights=null",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        *([f"--policy.scheduler_warmup_steps={max(1, steps // 10)}"] if policy == "diffusion" else []),
        *getattr(args, f"{policy}_args").split(),
        f"--steps={steps}",
        f"--batch_size={BATCH[policy]}",
        f"--num_workers={args.num_workers}",
        f"--save_freq={steps}",
        f"--log_freq={max(1, steps // 20)}",
        f"--seed={seed}",
        "--wandb.enable=false",
        f"--output_dir={run / 'lerobot'}",
    ]


def policy_path(policy: str, run: Path) -> Path:
    """Where a finished run keeps what ``lerobot-eval --policy.path`` loads."""
    if policy == "magvla":
        return run / "policy"
    return run / "lerobot" / "checkpoints" / "last" / "pretrained_model"


def calibrate(policy: str, ds: Path, args: argparse.Namespace) -> dict[str, float]:
    """Start-up and seconds per step of ``policy``'s trainer here: two runs, short and long, the slope between."""
    short, long = args.calibration_steps
    times = {}
    for steps in (short, long):
        run = args.out / "calibration" / f"{policy}_{steps}"
        if run.exists():
            shutil.rmtree(run)
        cmd = _train_command(policy, ds, run, 0, steps, args)
        times[steps] = _run(cmd, args.out / "logs" / f"calibrate_{policy}_{steps}.log")
    per_step = max((times[long] - times[short]) / (long - short), 1e-3)
    return {"startup_s": max(0.0, times[short] - short * per_step), "s_per_step": per_step, "runs_s": times}


def steps_for(policy: str, ds: Path, args: argparse.Namespace) -> int:
    """``policy``'s steps: --steps where given, else what fits --budget-s by the calibration (measured once)."""
    if policy in args.steps:
        return args.steps[policy]
    path = args.results / "calibration.json"
    cal = json.loads(path.read_text()) if path.exists() else {}
    if policy not in cal:
        cal[policy] = calibrate(policy, ds, args)
        cal[policy]["budget_s"] = args.budget_s
        cal[policy]["steps"] = max(1, int((args.budget_s - cal[policy]["startup_s"]) / cal[policy]["s_per_step"]))
        _write_json(path, cal)
    return int(cal[policy]["steps"])


def train(policy: str, seed: int, ds: Path, args: argparse.Namespace) -> Path:
    run = args.out / "runs" / f"{policy}_s{seed}"
    done = run / "train.json"
    if done.exists() and policy_path(policy, run).exists():
        return run
    steps = steps_for(policy, ds, args)
    if run.exists():  # an earlier try that did not finish: lerobot-train refuses an existing output folder
        shutil.rmtree(run)
    cmd = _train_command(policy, ds, run, seed, steps, args)
    wall = _run(cmd, args.out / "logs" / f"train_{policy}_s{seed}.log")
    _write_json(done, {"policy": policy, "seed": seed, "steps": steps, "wall_s": wall, "command": cmd})
    return run


# ---------------------------------------------------------------------------------------------------- evaluation


def evaluate(policy: str, seed: int, task: str, run: Path, args: argparse.Namespace) -> dict:
    name = f"{policy}_s{seed}_{task}"
    result_path = args.results / f"{name}.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    out = args.out / "eval" / name
    cmd = [
        str(BIN / "lerobot-eval"),
        "--env.type=magvla",
        f"--env.task={task}",
        f"--env.episode_length={args.episode_length}",
        f"--env.image_width={args.image_width}",
        f"--env.image_height={args.image_height}",
        f"--policy.path={policy_path(policy, run)}",
        "--policy.device=cpu",
        f"--eval.n_episodes={args.layouts}",
        "--eval.batch_size=1",
        "--seed=1000",
        f"--output_dir={out}",
    ]
    threads = {"OMP_NUM_THREADS": str(args.eval_threads), "MKL_NUM_THREADS": str(args.eval_threads)}
    env = None if all(os.environ.get(k) == v for k, v in threads.items()) else {**os.environ, **threads}
    info = out / "eval_info.json"  # lerobot-eval writes it last: one there whole is a finished evaluation
    successes = _successes(json.loads(info.read_text())) if info.exists() else []
    wall: float | None = None  # (unknown for a finished evaluation read back)
    if len(successes) != args.layouts:
        if out.exists():
            shutil.rmtree(out)
        wall = _run(cmd, args.out / "logs" / f"eval_{name}.log", env=env)
        successes = _successes(json.loads(info.read_text()))
    episodes = [{"layout": FIRST_LAYOUT + i, "success": s} for i, s in enumerate(successes)]
    train_info = json.loads((run / "train.json").read_text())
    result = {
        "policy": policy,
        "seed": seed,
        "task": task,
        "steps": train_info["steps"],
        "train_wall_s": train_info["wall_s"],
        "eval_wall_s": wall,
        "episodes": episodes,
        "command": cmd,
    }
    _write_json(result_path, result)
    return result


def _successes(info: dict) -> list[bool]:
    """Each episode's success from lerobot-eval's eval_info.json (one task: ``per_task[0].metrics.successes``, in
    episode order; with --eval.batch_size=1 episode i is reset with seed 1000 + i, layout 10000 + i)."""
    (task,) = info["per_task"]
    return [bool(s) for s in task["metrics"]["successes"]]


def progress_successes(log: Path) -> list[bool]:
    """Each finished episode's success from lerobot-eval's own progress line in ``log``, for an evaluation stopped
    before it wrote eval_info.json: its bar shows ``k/N ... running_success_rate=R%``, and the first line at count
    k carries the rate over the first k episodes (the next episode's rate is posted before the count moves on)."""
    import re

    text = log.read_text(errors="replace").replace("\r", "\n")
    first: dict[int, float] = {}
    for count, rate in re.findall(
        r"Stepping through eval batches:.*?\|\s*(\d+)/\d+ .*?running_success_rate=([\d.]+)%", text
    ):
        first.setdefault(int(count), float(rate))
    wins = [round(first[k] * k / 100) for k in range(1, max(first, default=0) + 1) if k in first]
    if len(wins) != max(first, default=0):
        raise ValueError(f"{log}: the progress line skips a count")
    return [b > a for a, b in zip([0, *wins], wins, strict=False)]


def salvage(policy: str, seed: int, task: str, run: Path, args: argparse.Namespace) -> None:
    """--salvage: the finished episodes of an evaluation that was stopped (the session's time ran out) as a result
    marked partial, from its log; a later run without --salvage evaluates it whole."""
    name = f"{policy}_s{seed}_{task}"
    if (args.results / f"{name}.json").exists():
        return
    successes = progress_successes(args.out / "logs" / f"eval_{name}.log")
    train_info = json.loads((run / "train.json").read_text())
    _write_json(
        args.results / f"{name}.json",
        {
            "policy": policy,
            "seed": seed,
            "task": task,
            "steps": train_info["steps"],
            "train_wall_s": train_info["wall_s"],
            "eval_wall_s": None,
            "partial": f"{len(successes)} of {args.layouts} layouts, from lerobot-eval's progress line",
            "episodes": [{"layout": FIRST_LAYOUT + i, "success": ok} for i, ok in enumerate(successes)],
        },
    )


# -------------------------------------------------------------------------------------------------------- tables


def tables(results: Path) -> dict:
    """Success per policy and task: pooled over seeds with its 95 % interval, each seed's, their mean and worst."""
    rows: dict[str, dict[str, dict]] = {}
    for path in sorted(results.glob("*_s*_*.json")):
        r = json.loads(path.read_text())
        cell = rows.setdefault(r["policy"], {}).setdefault(r["task"], {"seeds": {}})
        wins = sum(e["success"] for e in r["episodes"])
        cell["seeds"][str(r["seed"])] = {
            "successes": wins,
            "n": len(r["episodes"]),
            "rate": wins / max(1, len(r["episodes"])),
            "interval": wilson(wins, len(r["episodes"])),
            "steps": r["steps"],
            "train_wall_s": r["train_wall_s"],
            "layouts": [e["layout"] for e in r["episodes"]],
            "partial": bool(r.get("partial")),
        }
    for cells in rows.values():
        for cell in cells.values():
            seeds = list(cell["seeds"].values())
            wins, n = sum(s["successes"] for s in seeds), sum(s["n"] for s in seeds)
            cell.update(
                successes=wins,
                n=n,
                rate=wins / max(1, n),
                interval=wilson(wins, n),
                mean_of_seeds=sum(s["rate"] for s in seeds) / len(seeds),
                worst_seed=min(s["rate"] for s in seeds),
                same_layouts=len({tuple(s["layouts"]) for s in seeds}) == 1,
                partial=any(s["partial"] for s in seeds),
            )
    return rows


def markdown(rows: dict) -> str:
    tasks = sorted({t for cells in rows.values() for t in cells})
    head = "| policy | " + " | ".join(f"task {t}" for t in tasks) + " |"
    lines = [head, "|---|" + "---:|" * len(tasks)]
    for policy in [p for p in POLICIES if p in rows]:
        cells = []
        for t in tasks:
            c = rows[policy].get(t)
            if c is None:
                cells.append("—")
                continue
            lo, hi = c["interval"]
            mark = " (partial)" if c["partial"] else ""
            cells.append(f"{c['rate']:.0%} ({c['successes']}/{c['n']}, {lo:.0%}–{hi:.0%}){mark}")
        lines.append(f"| {LABELS[policy]} | " + " | ".join(cells) + " |")
    lines += ["", "| policy | seed | steps | training | " + " | ".join(f"task {t}" for t in tasks) + " |"]
    lines.append("|---|---:|---:|---:|" + "---:|" * len(tasks))
    for policy in [p for p in POLICIES if p in rows]:
        seeds = sorted({s for c in rows[policy].values() for s in c["seeds"]}, key=int)
        for seed in seeds:
            some = next(c["seeds"][seed] for c in rows[policy].values() if seed in c["seeds"])
            cells = []
            for t in tasks:
                s = rows[policy].get(t, {}).get("seeds", {}).get(seed)
                if s is None:
                    cells.append("—")
                else:
                    lo, hi = s["interval"]
                    mark = f" ({s['n']} layouts)" if s["partial"] else ""
                    cells.append(f"{s['rate']:.0%} [{lo:.0%}–{hi:.0%}]{mark}")
            lines.append(
                f"| {LABELS[policy]} | {seed} | {some['steps']} | {some['train_wall_s']:.0f} s | "
                + " | ".join(cells)
                + " |"
            )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------- main


def _steps(text: str) -> dict[str, int]:
    """``act=2,diffusion=2`` -> {"act": 2, "diffusion": 2}."""
    out = {}
    for part in filter(None, text.split(",")):
        name, _, value = part.partition("=")
        if name not in POLICIES or not value.isdigit() or int(value) < 1:
            raise argparse.ArgumentTypeError(f"--steps takes POLICY=N,... with POLICY one of {', '.join(POLICIES)}")
        out[name] = int(value)
    return out


def main(argv: list[str] | None = None, run: Any = None) -> int:
    """The command line (module docstring); ``run(cmd, log, env) -> wall_s`` runs each program (default: a
    subprocess)."""
    global RUNNER
    RUNNER = run or _subprocess
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("out", type=Path, help="Working folder (resumable).")
    parser.add_argument("--table", action="store_true", help="Only print the tables of what is in the results.")
    parser.add_argument(
        "--salvage", action="store_true", help="Record the finished episodes of stopped evaluations, marked partial."
    )
    parser.add_argument("--json", action="store_true", help="Print the tables as JSON.")
    parser.add_argument("--results", type=Path, help="Where the per-run results go (default OUT/results).")
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="Training seeds (default 0 1 2).")
    parser.add_argument("--tasks", nargs="+", default=["A", "B", "C"], choices=["A", "B", "C"])
    parser.add_argument("--layouts", type=int, default=50, help="Unseen layouts a task, from 10000 (default 50).")
    parser.add_argument("--episode-length", type=int, default=600, help="Control steps a trial (600: 60 s).")
    parser.add_argument("--budget-s", type=float, default=600.0, help="Training wall time a run, s (default 600).")
    parser.add_argument("--steps", type=_steps, default={}, help="POLICY=N,...: fixed steps instead of the budget.")
    parser.add_argument("--calibration-steps", type=int, nargs=2, default=[10, 110], metavar=("SHORT", "LONG"))
    parser.add_argument("--image-width", type=int, default=160, help="Frame width the dataset and env use, px.")
    parser.add_argument("--image-height", type=int, default=120, help="Frame height the dataset and env use, px.")
    parser.add_argument("--episodes", type=int, default=25, help="Recorded episodes a task (default 25: 75).")
    parser.add_argument("--raw", type=Path, help="A labelled session to build from instead of recording one.")
    parser.add_argument("--dataset", type=Path, help="A dataset built at the frame size, instead of OUT/DS.")
    parser.add_argument("--record-args", default="", help="More options of each magvla record (toy size).")
    parser.add_argument("--build-args", default="", help="More options of magvla build-dataset.")
    parser.add_argument("--magvla-preset", default="cpu", help="Mag-VLA's preset (default cpu).")
    parser.add_argument("--act-args", default="", help="More --policy.* options of ACT's lerobot-train (toy size).")
    parser.add_argument("--diffusion-args", default="", help="More --policy.* options of Diffusion's lerobot-train.")
    parser.add_argument("--eval-threads", type=int, default=1, help="Torch threads of each lerobot-eval.")
    parser.add_argument("--num-workers", type=int, default=1, help="lerobot-train's data loader processes.")
    parser.add_argument("--jobs", type=int, default=2, help="lerobot-eval runs at once (one core each).")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    args.results = args.results or args.out / "results"
    if args.salvage:
        for seed in args.seeds:
            for policy in args.policies:
                for task in args.tasks:
                    salvage(policy, seed, task, args.out / "runs" / f"{policy}_s{seed}", args)
    elif not args.table:
        ds = data(args)
        same_dataset(ds, args)
        from concurrent.futures import ThreadPoolExecutor

        for policy in args.policies:  # every trainer measured first, on a quiet machine
            steps_for(policy, ds, args)
        for seed in args.seeds:
            runs = {policy: train(policy, seed, ds, args) for policy in args.policies}  # one at a time, all cores
            with ThreadPoolExecutor(max_workers=args.jobs) as pool:  # then the seed's evaluations, one core each
                jobs = [pool.submit(evaluate, p, seed, t, runs[p], args) for p in args.policies for t in args.tasks]
                for job in jobs:
                    job.result()
    rows = tables(args.results)
    print(json.dumps(rows) if args.json else markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
