"""The GPU benchmarks run end to end at a toy size on the CPU (so benchmarks/gpu.sh is ready when a GPU is lent),
without the dataset stack the GPU image lacks."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests import zygote

ROOT = Path(__file__).resolve().parents[1]
BLOCKER = """
import importlib.abc, runpy, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in {"mcap", "foxglove", "lerobot", "av", "rerun", "datasets", "typer"}:
            raise ImportError("not on the GPU image: " + name)
sys.meta_path.insert(0, Block())
runs, args = [], []
for arg in sys.argv[1:] + ["::"]:  # SCRIPT ARGS :: SCRIPT ARGS ...: one after another, in this one interpreter
    if arg != "::":
        args.append(arg)
        continue
    sys.argv, args = args, []
    runpy.run_path(sys.argv[0], run_name="__main__")
"""


def _run(*runs: tuple[str, ...]) -> list[dict]:
    """Each ``(script, *args)`` with ``--json``, one after another in one fresh interpreter that cannot import the
    dataset stack (``BLOCKER``); each one's JSON, in order."""
    argv = [a for script, *args in runs for a in ("::", str(ROOT / "benchmarks" / script), *args, "--json")][1:]
    done = subprocess.run([sys.executable, "-c", BLOCKER, *argv], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    decoder, text, out = json.JSONDecoder(), done.stdout, []
    while text.strip():
        result, end = decoder.raw_decode(text.lstrip())
        out.append(result)
        text = text.lstrip()[end:]
    assert len(out) == len(runs), done.stdout[-2000:]
    return out


def test_control_step_and_train_step_benchmarks_run_without_the_dataset_stack() -> None:
    step, train = _run(
        ("inference.py", "--config", "tiny", "--steps", "4"),
        ("train_step.py", "--config", "tiny", "--batch", "4", "--micro-batch", "2", "--steps", "1"),
    )
    assert step["cached_ms_median"] > 0 and step["uncached_ms_median"] > 0 and step["image_size"] == 56
    assert train["accumulation"] == 2 and train["data"] == "synthetic" and train["step_s_median"] > 0
    assert 0 < train["trainable_m"] < train["params_m"]  # LoRA: the language model itself stays frozen


def test_the_image_free_direction_baselines_score_a_split(sim_ds: Path) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from direction_baselines import baselines
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    scores = baselines(sim_ds / "val")
    assert scores["zero"]["direction_accuracy"] == 0.0 and scores["zero"]["moving_steps"] > 0
    assert 0.5 < scores["last step"]["direction_accuracy"] <= 1.0  # the recorded arms move smoothly
    assert (
        scores["smoothed truth"]["rmse_overall"] < scores["last step"]["rmse_overall"] < scores["zero"]["rmse_overall"]
    )


def test_contact_losses_count_the_simulators_losses_and_the_kept_spans_start(sim_raw: Path) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from contact_losses import _spans_without, contact_losses, episode_contacts
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    import numpy as np

    from magvla_data.record.reader import read_episode
    from magvla_data.record.session import Session

    t = np.arange(10) * 0.5
    contact = np.array([0, 0, 1, 1, 0, 0, 0, 1, 0, 0], dtype=bool)
    assert _spans_without(t, contact) == [(2.0, 3.5), (4.0, None)]  # before the first contact is approach

    out = contact_losses([sim_raw], min_s=1.0)
    session = Session.open(sim_raw, create=False)
    finished = [e for e in session.episodes if e.status in ("complete", "timeout")]
    assert sum(t["episodes"] for t in out["tasks"].values()) == len(finished) > 0
    assert set(out["tasks"]) == {e.task for e in finished}
    for row in out["tasks"].values():
        assert row["regained"] <= row["losses"] and row["lose_contact"] <= row["episodes"]
        assert row["start_in_transport"] <= row["start_without_contact"] == row["episodes"]  # demos start apart
        assert 0.0 <= row["no_contact_share"] <= 1.0

    # a kept span that starts while the robot pushes: the span's start is what counts, not the file's
    entry = finished[0]
    episode = read_episode(session.path_of(entry), with_frames=False)
    truth = episode.topics["/sim/ground_truth"]
    start_ns = episode.meta["start_host_ns"]
    pushing = [(g["host_ns"] - start_ns) / 1e9 for g in truth if g["contact"] and g["phase"] == 1]
    assert pushing, "the fixture's first episode engages the cargo"
    row = episode_contacts(session.path_of(entry), (pushing[0], pushing[-1]), 1.0)
    assert row is not None and row["start_contact"] and row["engaged"] and row["start_phase"] == 1
    whole = episode_contacts(session.path_of(entry), None, 1.0)
    assert whole is not None and not whole["start_contact"] and whole["start_phase"] == 0


@pytest.mark.slow
def test_the_hardware_against_sim_benchmark_runs_both_backends_on_the_same_layout(
    tiny_run: Path, tmp_path: Path
) -> None:
    """benchmarks/hw_vs_sim.py at toy size: one layout through the sim rollout and through the lab rig's code path
    (the real SDK packages over the stand-ins, FFmpeg reading the pipe), scored from the simulator's truth."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from hw_vs_sim import compare, run_backend, table, wilson
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    assert wilson(16, 20) == pytest.approx((0.5840, 0.9193), abs=1e-4)  # the textbook 80 % of 20
    assert wilson(0, 20)[0] == 0.0 and wilson(20, 20)[1] == 1.0
    options = os.environ.get("OPENCV_FFMPEG_CAPTURE_OPTIONS")
    runs = {b: run_backend(tiny_run, b, "B", 1, 10003, 2.0, 0.5) for b in ("sim", "hardware")}
    # the bridge's FFmpeg options (a live MJPEG stream) were the trial's only: a video file opened later in this
    # process still reads (tests/rig/test_camera.py read no frame after them)
    assert os.environ.get("OPENCV_FFMPEG_CAPTURE_OPTIONS") == options
    sim, hw = runs["sim"]["results"][0], runs["hardware"]["results"][0]
    assert sim["seed"] == hw["seed"] == 10003 and sim["steps"] == 20  # 2 s at 10 Hz, simulated
    assert hw["ended_by"] == "emergency_stop" and hw["duration_s"] >= 2.0  # the simulator's clock ended it
    assert 5 <= hw["inferences"] <= hw["steps"] and hw["moved_ticks"] > 1  # the policy's gotos moved the uMp
    c = compare(runs["sim"], runs["hardware"])
    assert c["trials"] == 1 and c["transport"]["sim_interval95"] == [0.0, pytest.approx(0.7935, abs=1e-4)]
    for backend, result in runs.items():
        (tmp_path / f"{backend}_B.json").write_text(json.dumps(result))
    assert "| B | 10003–10003 |" in table(tmp_path)
    with pytest.raises(ValueError, match="different layouts"):
        compare(runs["sim"], {**runs["hardware"], "results": [{**hw, "seed": 1}]})


@pytest.mark.slow
def test_the_build_benchmark_runs_both_paths_at_toy_size() -> None:
    """benchmarks/build_dataset.py end to end on three 2 s episodes: magvla's build and LeRobot's default path write
    the same features (LeRobot's add_frame refuses a frame that lacks one), and the ratio comes out."""
    result = _script("build_dataset.py", "--episodes", "3", "--max-duration", "2", "--codec-frames", "6")
    assert result["episodes"] == 3 and result["frames_10hz"] > 0 and result["speedup"] > 0
    assert len(result["codecs"]) == 5 and all(c["psnr_db"] > 20 for c in result["codecs"].values())


def _entry_point(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> float:
    """``cmd`` (a console script of this environment: magvla, lerobot-train, lerobot-eval) through its entry point
    in this process, its output in ``log``: what the program does, without a new interpreter's imports (~6 s of
    CPU a LeRobot program). LeRobot's logging handlers are put back as they were after it."""
    import logging
    import time
    from importlib.metadata import entry_points

    (point,) = entry_points(group="console_scripts", name=Path(cmd[0]).name)
    root, argv = logging.getLogger(), sys.argv
    handlers, level = list(root.handlers), root.level
    start = time.perf_counter()
    with log.open("w") as out, contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        sys.argv = [cmd[0], *cmd[1:]]
        try:
            code = point.load()()
        except SystemExit as exit_:
            code = exit_.code
        finally:
            sys.argv = argv
            root.handlers[:], root.level = handlers, level
    assert env is None or all(os.environ.get(k) == v for k, v in env.items())  # (the suite's threads: one)
    assert code in (0, None), f"{cmd[0]} exited {code}: {log.read_text()[-3000:]}"
    return time.perf_counter() - start


def test_the_peer_benchmark_trains_and_scores_each_policy_through_lerobots_tools(
    docs_raw: Path, tmp_path: Path
) -> None:
    """benchmarks/peers.py at toy size: a session built at the benchmark's frame size, each policy trained (Mag-VLA
    by magvla train, ACT and Diffusion by lerobot-train) and scored by lerobot-eval --env.type=magvla on the same
    layout; the tables come from the results files alone, and a second run trains and scores nothing again."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import peers
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    out = tmp_path / "peers"
    toy = [
        *(str(out), "--raw", str(docs_raw), "--image-width", "64", "--image-height", "48"),
        *("--build-args=--include-timeout --preset ultrafast", "--seeds", "0", "--tasks", "B", "--layouts", "1"),
        *("--episode-length", "2", "--magvla-preset", "cpu-tiny", "--num-workers", "0", "--jobs", "1"),
        *("--steps", "magvla=1,act=1,diffusion=1", "--act-args=--policy.dim_model=32 --policy.dim_feedforward=64"),
        "--diffusion-args=--policy.down_dims=[16,32] --policy.diffusion_step_embed_dim=16",
        f"--eval-threads={os.environ.get('OMP_NUM_THREADS', '1')}",
    ]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert peers.main([*toy, "--json"], run=_entry_point) == 0
    result = json.loads(printed.getvalue())
    assert set(result) == {"magvla", "act", "diffusion"}
    for policy, cells in result.items():
        cell = cells["B"]
        assert cell["n"] == 1 and cell["same_layouts"] and cell["seeds"]["0"]["layouts"] == [10_000], policy
        assert cell["seeds"]["0"]["steps"] == 1 and 0 <= cell["rate"] <= 1
    info = json.loads((out / "DS" / "train" / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.microscope"]["shape"] == [48, 64, 3]
    stamps = {p: p.stat().st_mtime_ns for p in (out / "results").glob("*_s0_B.json")}
    assert len(stamps) == 3

    def nothing_again(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> float:
        raise AssertionError(f"resumed, yet {cmd[0]} ran again")

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert peers.main(toy, run=nothing_again) == 0  # resumed: every stage's output is there
    assert "| LeRobot ACT | 0 | 1 |" in printed.getvalue()
    assert {p: p.stat().st_mtime_ns for p in (out / "results").glob("*_s0_B.json")} == stamps
    # an evaluation that finished but whose result was not written (the benchmark killed between) is read back
    (out / "results" / "act_s0_B.json").unlink()
    with contextlib.redirect_stdout(io.StringIO()):
        assert peers.main(toy, run=nothing_again) == 0
    read_back = json.loads((out / "results" / "act_s0_B.json").read_text())
    assert read_back["episodes"] == [{"layout": 10_000, "success": False}] and read_back["eval_wall_s"] is None
    # results measured on another dataset are not added to: a rebuild of the same session is byte-identical
    recorded = json.loads((out / "results" / "dataset.json").read_text())
    (out / "results" / "dataset.json").write_text(json.dumps({**recorded, "digest": "0" * 64}))
    with pytest.raises(SystemExit, match="is not the dataset the results in .* were measured on"):
        peers.main(toy, run=nothing_again)


def test_a_stopped_evaluation_keeps_its_finished_episodes_from_lerobot_evals_progress_line(tmp_path: Path) -> None:
    """peers.py --salvage reads each finished episode's success back from lerobot-eval's tqdm bar (as its log
    holds it, carriage returns and all): the first line at count k carries the rate over k episodes."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import peers
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    bar = "Stepping through eval batches:  {p}%|##  | {k}/50 [01:00<10:00, 60.0s/it, running_success_rate={r}%]"
    # episodes 1-2 fail, 3 succeeds, 4 fails, 5 succeeds: 0/1 0/2 1/3 1/4 2/5, each rate posted before the count moves
    shown = [(0, "0.0"), (1, "0.0"), (1, "0.0"), (2, "0.0"), (2, "33.3"), (3, "33.3"), (3, "25.0"), (4, "25.0")]
    shown += [(4, "40.0"), (5, "40.0")]
    log = tmp_path / "eval.log"
    log.write_text("Running rollout\r" + "\r".join(bar.format(p=2 * k, k=k, r=r) for k, r in shown) + "\n")
    assert peers.progress_successes(log) == [False, False, True, False, True]


def test_the_peer_table_in_the_results_page_is_the_committed_results() -> None:
    """docs/results.md's peer table is what ``peers.py --table`` prints from benchmarks/results/peers/ (the
    measured runs, one JSON each): the page cannot drift from the measurements, nor they from one dataset."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import peers
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    results = ROOT / "benchmarks" / "results" / "peers"
    rows = peers.tables(results)
    assert rows and all(c["same_layouts"] and c["n"] >= 50 for cells in rows.values() for c in cells.values())
    assert peers.markdown(rows) in (ROOT / "docs" / "results.md").read_text()
    assert len(json.loads((results / "dataset.json").read_text())["digest"]) == 64


def _script(script: str, *args: str) -> dict:
    """``benchmarks/SCRIPT ARGS --json`` at toy size, as ``python benchmarks/SCRIPT`` runs it (as ``__main__``, its
    folder on the path) but in this process, which has imported what it imports (a fresh interpreter spent 3-9 s
    a script importing torch, transformers or LeRobot); its JSON."""
    return json.loads(_script_output(script, *args, "--json"))


# the scripts whose programs (LeRobot's console scripts, magvla's) are forked from a zygote that has imported torch
# and transformers once (tests/zygote.py): ~5 s of CPU a program; five in lerobot_record.py, async_inference.py's
# policy server; in the test process's environment, which the plugin tests' programs share (tests/conftest.py)
FORKED = {"lerobot_record.py", "async_inference.py"}


def _script_output(script: str, *args: str) -> str:
    """What ``python benchmarks/SCRIPT ARGS`` prints, run in this process as ``_script`` runs it."""
    path = ROOT / "benchmarks" / script
    out = io.StringIO()
    argv, saved_path, saved_env = sys.argv, list(sys.path), dict(os.environ)
    sys.argv, sys.path[:0] = [str(path), *args], [str(path.parent)]
    forked = zygote.as_subprocess() if script in FORKED else contextlib.nullcontext()
    try:
        with contextlib.redirect_stdout(out), forked:
            runpy.run_path(str(path), run_name="__main__")
    except SystemExit as exit_:
        assert exit_.code in (0, None), f"{script} exited {exit_.code}"
    finally:
        sys.argv, sys.path[:] = argv, saved_path
        os.environ.clear()
        os.environ.update(saved_env)  # a script's setdefault (record_loop.py: HF_HUB_OFFLINE) stays its own
    return out.getvalue()


FLAGS_TOY = ("--tasks", "A", "--episodes", "1", "--seed", "8", "--max-duration", "6.5")  # label_flags.py's episode

# every benchmark script without a test of its own, at toy size: (script, arguments, what its figures must show)
TOY_RUNS = [
    ("sim_speed.py", ("--episodes", "1", "--frames", "5"), lambda r: r["physics_steps_per_s"] > 0),
    (
        "cpu_conv.py",
        ("--toy",),
        lambda r: r["toy"] and len(r["rows"]) == 3 and all(x["speedup"] > 0 for x in r["rows"]),
    ),
    ("preprocess_parity.py", ("--frames", "3"), lambda r: r["frames"] == 3 and r["model_input_vs_training_input"]),
    (
        "record_loop.py",
        ("--duration", "1", "--skip-lerobot"),
        lambda r: r["magvla"]["frames_written"] > 0 and "dropped_frames" in r["magvla"],
    ),
    (
        "phase_labels.py",
        ("--tasks", "A", "--per-style", "1", "--max-duration", "3"),
        lambda r: r["overall"]["episodes"] == 4 and 0 <= r["overall"]["frame_accuracy"] <= 1,
    ),
    (  # seed 8 of task A: the robot came alongside the cargo and took the track (flagged, labels right) before
        # the tracker's motion prior; a stall across the switch leaves its time unknown by as much, an occluded
        # cargo loses the track (at 1 s the occluder's edge passed for the cargo's motion: labels wrong): flagged;
        # (the groups in two runs, each with the clean episode, so that neither nears the 30 s a test may take)
        "label_flags.py",
        (*FLAGS_TOY, "--groups", "stall_far,stall_at_switch,occlusion_far,occlusion_at_switch"),
        lambda r: (
            r["clean"] == {"episodes": 1, "wrong": 0, "right_flagged": 0, "wrong_flagged": 0}
            and r["stall_far"]["right_flagged"] == 0
            and all(
                r[g]["right_flagged"] + r[g]["wrong_flagged"] == 1
                for g in ("stall_at_switch", "occlusion_far", "occlusion_at_switch")
            )
            and r["occlusion_far"]["wrong"] == r["occlusion_far"]["wrong_flagged"] == 1
            and "drift_before" not in r
        ),
    ),
    (  # the same episode: a cargo that drifted before the robot came is labelled early and flagged (still while
        # the arms drive), one that stuck at the switch is flagged (a slow start), its labels right (the simulator's
        # switch waited); switch at 4.6 s, the stick to 6.1 s
        "label_flags.py",
        (*FLAGS_TOY, "--groups", "drift_before,stick_at_switch"),
        lambda r: (
            r["clean"] == {"episodes": 1, "wrong": 0, "right_flagged": 0, "wrong_flagged": 0}
            and r["stick_at_switch"]["right_flagged"] + r["stick_at_switch"]["wrong_flagged"] == 1
            and r["drift_before"]["wrong"] == r["drift_before"]["wrong_flagged"] == 1
            and "stall_far" not in r
        ),
    ),
    (
        "extra_camera.py",
        ("--frames", "6", "--repeats", "1"),
        lambda r: r["frames"] == 6 and math.isfinite(r["camera_ms_per_frame"]),
    ),
    (  # both recorders killed 0.5 s into their own episodes; how much each kept is the figure, not checked here (a
        # starved process on a loaded machine keeps less), but each recorded, was killed, and was read back
        "lerobot_record.py",
        ("--duration", "1", "--kill-at", "0.5"),
        lambda r: (
            r["magvla"]["frames"] > 0
            and r["lerobot"]["frames"] > 0
            and r["magvla_kill"]["status"] == "recovered"
            and r["magvla_kill"]["kept_s"] >= 0
            and r["lerobot_kill"]["recorded_before_kill_s"] >= 0
            and r["lerobot_kill"]["load"]
        ),
    ),
    (
        "build_profile.py",
        ("--episodes", "3", "--max-duration", "2"),
        lambda r: r["episodes"] == 3 and r["frames_10hz"] > 0 and r["read_and_check_ms_per_frame"] > 0,
    ),
]


def _toy_ids() -> list[str]:
    """Each run's script, numbered where a script has several runs (label_flags.py-0, label_flags.py-1)."""
    scripts = [run[0] for run in TOY_RUNS]
    return [s if scripts.count(s) == 1 else f"{s}-{scripts[:i].count(s)}" for i, s in enumerate(scripts)]


@pytest.mark.parametrize(("script", "args", "check"), TOY_RUNS, ids=_toy_ids())
def test_a_benchmark_script_gives_its_figures_at_toy_size(script: str, args: tuple[str, ...], check) -> None:
    assert check(_script(script, *args))


def test_the_loader_benchmark_compares_both_loaders_at_toy_size(docs_ds: Path, tmp_path: Path) -> None:
    shutil.copytree(docs_ds, tmp_path / "DS")  # the benchmark writes its cache beside the split
    r = _script("loader.py", "--dataset", str(tmp_path / "DS"), "--samples", "3", "--image-size", "56")
    assert r["samples"] == 3 and r["train_frames"] > 0 and r["speedup"] > 0 and r["magvla_cache_build_s"] > 0
    assert not (tmp_path / "DS" / "train" / ".magvla_cache_bench").exists()  # it cleans up after itself


def test_the_review_benchmark_times_the_page_against_reading_the_files(docs_raw: Path) -> None:
    r = _script("review_speed.py", str(docs_raw), "--episodes", "1", "--seeks", "3")
    assert r["episodes_in_session"] == 4 and r["episodes_measured"] == 1 and r["seeks_measured"] == 3
    assert r["list"]["ms"] > 0 and r["list"]["episode_rows_ms"] > 0
    assert r["first_frame"]["p50_ms"] > 0 and r["first_frame"]["read_episode_p50_ms"] > 0
    assert set(r["within_goals"]) == {"list", "first_frame", "seek"}


def test_the_ab_pipeline_benchmark_times_record_label_and_build_and_keeps_what_it_finds(tmp_path: Path) -> None:
    r = _script("ab_pipeline.py", str(tmp_path / "OUT"), "--episodes", "1", "--max-duration", "3")
    assert r["frames"] > 0 and r["record_x_real_time"] > 0 and r["label_s_per_episode"] > 0
    assert r["build_ms_per_frame"] > 0 and (tmp_path / "OUT" / "DS" / "split.json").is_file()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("not the benchmark's")
    with pytest.raises(AssertionError, match="exited 2"):  # a folder that holds anything is refused, left as it was
        _script_output("ab_pipeline.py", str(tmp_path / "mine"))
    assert (tmp_path / "mine" / "notes.txt").read_text() == "not the benchmark's"


def test_the_tiny_checkpoint_script_writes_a_checkpoint_plain_transformers_loads(tmp_path: Path) -> None:
    r = _script("tiny_checkpoint.py", "--family", "qwen2.5-vl", "--out", str(tmp_path / "tiny"), "--image-size", "56")
    assert r["family"] == "qwen2.5-vl" and r["preset"] == "magvla-7b"
    from transformers import AutoConfig

    assert AutoConfig.from_pretrained(r["out"]).model_type.startswith("qwen2")


# the scripts the tests above do not run yet (each needs a toy size of its own); a new script must not join them
# the pipelines at toy size: two 3 s episodes a task (built with x264 ultrafast), cpu-tiny for 2 steps, task A, one 2 s
# trial
TOY_PIPELINE = {
    "EPISODES": "2", "RECORD_ARGS": "--max-duration 3", "STEPS": "2",
    "BUILD_ARGS": "--include-timeout --vcodec h264 --preset ultrafast",
    "HEAD_STEPS": "2", "TRAIN_ARGS": "--preset cpu-tiny --batch-size 4", "TASKS": "A", "HEADS": "act",
    "LONG_STEPS": "2", "LONG_HEADS": "", "ROLLOUT_ARGS": "--max-duration 2", "LATENCIES": "0", "EXECUTIONS": "ensemble",
    "ROUNDS": "1",
    "CORRECTION_ARGS": "--max-duration 4 --stall 1 --takeover-max 3",  # a takeover after the policy's first 2 s
}  # fmt: skip


def _pipeline(script: str, out: Path, *args: str) -> list[list[str]]:
    """``bash benchmarks/SCRIPT OUT ARGS`` at toy size (``TOY_PIPELINE``), its magvla commands served in this process
    (tests/magvla_server.py); the commands it ran."""
    return _served(["bash", f"benchmarks/{script}", str(out), *args], out)


def _served(command: list[str], out: Path) -> list[list[str]]:
    """``command`` (a benchmark script) at toy size, its magvla commands served in this process; the ones it ran."""
    from tests.magvla_server import in_process_magvla

    with in_process_magvla(out.parent) as (server_env, served):
        env = {**os.environ, **server_env, **TOY_PIPELINE, "PYTHON": sys.executable}
        done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0, (command, done.stderr[-3000:], served[-3:])
    return served


@pytest.fixture(scope="session")
def paper_session_toy(computed_once, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """paper_session.sh's session and dataset at toy size (OUT/RAW, OUT/DS, labels.json, build.json), which every
    pipeline script starts from; read-only to the tests. Made in a test of its own: with the pipeline after it, one
    test's item took 29-35 s."""

    def run() -> Path:
        out = tmp_path_factory.mktemp("session") / "OUT"
        out.mkdir()
        source = 'OUT="$1"; M="$MAGVLA"; source benchmarks/paper_session.sh'
        served = _served(["bash", "-c", source, "paper_session.sh", str(out)], out)
        assert [a[0] for a in served] == ["record", "record", "record", "label-phases", "build-dataset"]
        return out

    return computed_once("paper_session_toy", run)


@pytest.fixture(scope="session")
def paper_scale_toy(paper_session_toy: Path, computed_once, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """paper_scale_sim.sh's OUT at toy size, from paper_session.sh's session and dataset; read-only to the tests."""

    def run() -> Path:
        out = shutil.copytree(paper_session_toy, tmp_path_factory.mktemp("pipeline") / "OUT")
        served = _pipeline("paper_scale_sim.sh", out, "1")
        assert served[0][0] == "train"  # the session and dataset were there: the script went on from them
        return out

    return computed_once("paper_scale_toy", run)


@pytest.mark.slow
def test_the_paper_session_is_recorded_labelled_and_built_at_toy_size(paper_session_toy: Path) -> None:
    """paper_session.sh: every task's episodes recorded, labelled (against the simulator's phases) and built."""
    labels = json.loads((paper_session_toy / "labels.json").read_text())
    build = json.loads((paper_session_toy / "build.json").read_text())
    assert len(labels["episodes"]) == 6 and labels["frame_accuracy"] >= 0.95, labels
    assert sum(build["episodes"].values()) == 6 and set(build["tasks"]["train"]) == {"A", "B", "C"}, build


@pytest.mark.slow
def test_the_paper_scale_pipeline_runs_at_toy_size_and_its_table_reads_what_it_wrote(paper_scale_toy: Path) -> None:
    results = _script_output("results_tables.py", str(paper_scale_toy))
    assert re.search(r"^\| ACT \| A \| 1 \| \d+% \| \d+% \|", results, re.M), results
    assert re.search(r"^- train_act2: 2 steps", results, re.M), results  # the longer ACT (LONG_STEPS)


@pytest.mark.slow
def test_the_latency_pipeline_runs_at_toy_size_and_its_table_reads_what_it_wrote(
    paper_scale_toy: Path, tmp_path: Path
) -> None:
    out = shutil.copytree(paper_scale_toy, tmp_path / "OUT")  # its session and run, as on a day's run
    _pipeline("latency_sim.sh", out, "1")
    latency = _script_output("latency_tables.py", str(out))
    assert re.search(r"^\| ensemble \| 0 ms \| \d+% / \d+% \| — \| — \|", latency, re.M), latency


@pytest.mark.slow
def test_the_corrections_pipeline_runs_at_toy_size_and_its_table_reads_what_it_wrote(
    paper_scale_toy: Path, tmp_path: Path
) -> None:
    out = shutil.copytree(paper_scale_toy, tmp_path / "OUT")
    _pipeline("corrections_sim.sh", out, "1", "1")
    corrections = _script_output("corrections_tables.py", str(out), "2")
    assert re.search(r"^\| 1 \| A \| 1 \| \d+% \| 1 \|", corrections, re.M), corrections
    assert re.search(r"^\| DEMO \| \d+ \| 0 \| 0 \| \d+ \|$", corrections, re.M), corrections
    for run in ("act2", "corr1", "demo"):
        assert re.search(rf"^\| {run} \| \d+% / \d+% \| — \| — \|", corrections, re.M), corrections


WITHOUT_A_TOY_RUN: set[str] = set()


def test_every_benchmark_script_runs_at_toy_size_here_or_is_listed_without() -> None:
    scripts = {p.name for p in (ROOT / "benchmarks").iterdir() if p.suffix in (".py", ".sh")}
    text = Path(__file__).read_text().split("WITHOUT_A_TOY_RUN: set[str] =")[0]
    run = {name for name in scripts if f'"{name}"' in text or f"benchmarks/{name} " in text or name[:-3] in text}
    others = [p for p in (ROOT / "tests").rglob("test_*.py") if p != Path(__file__)]  # a toy run in its own test
    in_others = ('"benchmarks" / "{}"', '_script("{}"')
    run |= {name for name in scripts if any(f.format(name) in p.read_text() for p in others for f in in_others)}
    run.add("gpu.sh")  # needs CUDA; what it runs (inference.py, train_step.py) runs above on the CPU
    assert scripts - run == WITHOUT_A_TOY_RUN, sorted((scripts - run) ^ WITHOUT_A_TOY_RUN)
