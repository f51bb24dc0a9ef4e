"""train / evaluate / replay / rollout from the command line: outputs, JSON keys, one-line errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from tests.synthetic import train_argv

runner = CliRunner()


def _one_line_error(result, text: str) -> None:  # noqa: ANN001
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("magvla: error: ") and text in lines[0], result.output


def test_train_from_the_cli_writes_a_run(sim_ds: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import magvla_model.train as train_module
    from magvla_model.data import SplitData

    draws: list[np.ndarray | None] = []
    step_rows = train_module.step_rows
    monkeypatch.setattr(train_module, "step_rows", lambda *a: draws.append(a[4]) or step_rows(*a))
    run = tmp_path / "RUN"
    options = ["--steps", "2", "--batch-size", "4", "--eval-every", "2", "--head", "mlp", "--json"]
    options += ["--motion-token", "--motion-token-dropout", "0.25", "--keyframe-weight", "0.5"]
    args = train_argv(sim_ds, run, "cpu-tiny", *options)
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["steps"] == 2 and summary["val"]["step"] == 2
    config = json.loads((run / "config.json").read_text())
    assert config["policy"]["head"]["kind"] == "mlp" and config["train"]["batch_size"] == 4
    assert config["policy"]["motion_token"] and config["policy"]["motion_token_dropout"] == 0.25
    assert config["train"]["keyframe_weight"] == 0.5
    e = SplitData(sim_ds / "train", config["policy"]["backbone"]["image_size"]).copycat_error()
    assert len(draws) == 2 and draws[0] is not None  # the run drew its samples by the keyframe weight
    np.testing.assert_allclose(draws[0], train_module.keyframe_probabilities(e, 0.5), rtol=1e-6)
    _one_line_error(runner.invoke(app, args), "already exists")


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["train", "{ds}", "--out", "{tmp}/R", "--preset", "cpu-tni"], "did you mean cpu-tiny"),
        (["train", "{tmp}", "--out", "{tmp}/R"], "no train split"),
        (
            ["train", "{ds}", "--out", "{tmp}/R", "--head", "transformer"],
            "--head must be one of act, mlp, diffusion, flow, got 'transformer'",
        ),
        (
            ["train", "{ds}", "--out", "{tmp}/R", "--preset", "cpu-tiny", "--batch-size", "6", "--micro-batch", "4"],
            "--batch-size 6 must be a multiple of --micro-batch",
        ),
        (["train", "{ds}", "--out", "{tmp}/R", "--motion-token-dropout", "0.5"], "needs --motion-token"),
        (
            ["train", "{ds}", "--out", "{tmp}/R", "--motion-token", "--motion-token-dropout", "1"],
            "must be in [0, 1)",
        ),
        (
            ["train", "{ds}", "--out", "{tmp}/R", "--keyframe-weight", "2"],
            "--keyframe-weight must be in [0, 1], got 2.0",
        ),
        (["evaluate", "{tmp}", "--dataset", "{ds}/test"], "not a training run"),
        (["evaluate", "{run}", "--dataset", "{tmp}"], "not a dataset split"),
        (["rollout", "{run}", "--task", "D"], "--task must be one of A, B, C, got 'D'"),
        (["rollout", "{run}", "--backend", "hardware"], "needs --config"),
        (["rollout", "{run}", "--ensemble-decay", "-1"], "--ensemble-decay must be >= 0"),
        (["rollout", "{run}", "--state-envelope", "-5"], "--state-envelope must be >= 0 ticks"),
        (["replay", "{run}", "--dataset", "{ds}/test", "--episode", "9"], "no episode 9"),
        (["select", "{run}", "--first-seed", "10000"], "selection layouts must lie in 13000-19999"),
        (["select", "{run}", "--step", "4"], "no checkpoint at step 4 (it has 3, 6)"),
        (["select", "{run}", "--task", "D"], "--task must be one of A, B, C, got 'D'"),
        (["select", "{run}", "--plot", "{tmp}/select.jpg"], "--plot writes a PNG"),
        (["select", "{run}", "--jobs", "0"], "--jobs must be >= 1"),
        (["select", "{tmp}/NO_RUN"], "not a training run"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, text, sim_ds: Path, tiny_run: Path, tmp_path: Path) -> None:  # noqa: ANN001
    filled = [a.format(ds=sim_ds, tmp=tmp_path, run=tiny_run) for a in args]
    _one_line_error(runner.invoke(app, filled), text)


def test_evaluate_json_has_the_paper_metrics(tiny_run: Path, sim_ds: Path) -> None:
    result = runner.invoke(app, ["evaluate", str(tiny_run), "--dataset", str(sim_ds / "test"), "--json"])
    assert result.exit_code == 0, result.output
    m = json.loads(result.output)
    for key in (
        "rmse_overall",
        "rmse_approach",
        "rmse_transport",
        "rmse_x_left",
        "rmse_y_right",
        "endpoint_mean",
        "endpoint_median",
        "direction_accuracy",
        "mean_cosine",
        "phase_accuracy_overall",
        "phase_accuracy_approach",
        "phase_accuracy_transport",
    ):
        assert key in m
    assert m["head"] == "act" and set(m["per_task"]) <= {"A", "B", "C"}


def test_evaluate_several_runs_side_by_side(tiny_run: Path, sim_ds: Path, tmp_path: Path) -> None:
    out = tmp_path / "EVAL"
    args = [
        "evaluate",
        str(tiny_run),
        str(tiny_run / "policy"),
        "--name",
        "ACT",
        "--name",
        "again",
        "--dataset",
        str(sim_ds / "test"),
        "--out",
        str(out),
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    table = (out / "table.md").read_text()
    assert table.startswith("| Metric | ACT | again |") and "Phase Acc. (transport)" in table
    assert (out / "direction.png").read_bytes()[:4] == b"\x89PNG"
    assert set(json.loads((out / "metrics.json").read_text())) == {"ACT", "again"}


def test_replay_and_rollout_from_the_cli(tiny_run: Path, sim_ds: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "replay.rrd"
    result = runner.invoke(
        app, ["replay", str(tiny_run), "--dataset", str(sim_ds / "test"), "--save", str(rrd), "--json"]
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["episode"] == 0 and rrd.stat().st_size > 0
    once = ["rollout", str(tiny_run), "--task", "C", "--trials", "1", "--max-duration", "1"]
    result = runner.invoke(app, [*once, "--ensemble-decay", "0.5", "--state-envelope", "100", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["task"] == "C" and summary["trials"] == 1 and summary["config"]["decay"] == 0.5
    assert summary["config"]["state_envelope_ticks"] == 100
    assert {"approach_success_rate", "transport_success_rate"} <= set(summary)
    assert summary["latency_ms"] == 0 and summary["inference_ms"]["count"] == 10
    late = ["--latency-ms", "150", "--execution", "chunk", "--jpeg-quality", "0"]
    result = runner.invoke(app, ["rollout", str(tiny_run), "--trials", "1", "--max-duration", "1", *late, "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["latency_ms"] == 150 and summary["config"]["execution"] == "chunk"
    assert summary["config"]["jpeg_quality"] is None and summary["inference_ms"]["count"] == 4  # steps 0, 3, 6, 9


def test_select_from_the_cli_ranks_the_checkpoints_and_names_the_chosen_one(tiny_run: Path, tmp_path: Path) -> None:
    out, plot = tmp_path / "sel" / "select.json", tmp_path / "select.png"
    args = ["select", str(tiny_run), "--task", "A", "--trials", "1", "--max-duration", "1", "--first-seed", "13500"]
    result = runner.invoke(app, [*args, "--out", str(out), "--plot", str(plot), "--json"])
    assert result.exit_code == 0, result.output
    ranking = json.loads(result.output)
    assert ranking == json.loads(out.read_text()) and plot.read_bytes()[:4] == b"\x89PNG"
    assert [c["step"] for c in ranking["candidates"]] in ([3, 6], [6, 3])
    assert ranking["candidates"][0]["tasks"]["A"]["trials_detail"][0]["seed"] == 13_500
    result = runner.invoke(app, [*args, "--step", "6"])
    assert result.exit_code == 0, result.output
    assert "| **RUN@step-000006** (selected) | " in result.output
    assert f"selected RUN@step-000006: {tiny_run / 'checkpoints' / 'step-000006' / 'policy'}" in result.output


def test_an_interrupted_select_goes_on_where_it_stopped(
    tiny_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import magvla_model.select as select_module

    real_job, calls, killed = select_module._job, [], []

    def job(path: Path, config, task: str):  # noqa: ANN001, ANN202 - the third rollout is "killed", once
        calls.append((path.parent.name, task))
        if len(calls) == 3 and not killed:
            killed.append(task)
            raise KeyboardInterrupt
        return real_job(path, config, task)

    monkeypatch.setattr(select_module, "_job", job)
    out = tmp_path / "sel" / "select.json"
    args = ["select", str(tiny_run), "--task", "A", "--task", "B", "--trials", "1", "--max-duration", "1"]
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code != 0 and not out.exists()
    partial = json.loads((out.parent / "select.json.partial").read_text())
    assert [(Path(r["path"]).parent.name, r["task"]) for r in partial["rollouts"]] == calls[:2]
    calls.clear()
    result = runner.invoke(app, [*args, "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    assert "resuming: 2 of 4 rollouts" in result.output and len(calls) == 2  # only the two not yet made
    assert not (out.parent / "select.json.partial").exists()
    resumed = json.loads(out.read_text())
    calls.clear()
    fresh = runner.invoke(app, [*args, "--json"])  # no --out: nothing to resume, every rollout made again
    assert fresh.exit_code == 0 and len(calls) == 4

    def outcomes(ranking: dict) -> list:  # all but the measured inference time
        return [
            (c["name"], {t: s | {"inference_ms_p50": 0} for t, s in c["tasks"].items()}) for c in ranking["candidates"]
        ]

    assert outcomes(json.loads(fresh.output)) == outcomes(resumed)
    (out.parent / "select.json.partial").write_text("{not json")
    _one_line_error(runner.invoke(app, [*args, "--out", str(out)]), "not a selection's progress file")
    other = {"config": {"trials": 99}, "rollouts": [{"path": "x", "task": "A", "summary": {}}]}
    (out.parent / "select.json.partial").write_text(json.dumps(other))  # another configuration's: not reused
    calls.clear()
    assert runner.invoke(app, [*args, "--out", str(out)]).exit_code == 0 and len(calls) == 4


def test_select_names_a_damaged_candidate_before_any_rollout(tiny_run: Path, tmp_path: Path) -> None:
    import shutil

    broken = tmp_path / "RUN"
    shutil.copytree(tiny_run / "checkpoints" / "step-000003", broken / "checkpoints" / "step-000003")
    (broken / "checkpoints" / "step-000003" / "policy" / "heads.safetensors").write_bytes(b"not a safetensors file")
    result = runner.invoke(app, ["select", str(broken), "--trials", "1"])
    _one_line_error(result, f"{broken / 'checkpoints' / 'step-000003' / 'policy'}: cannot load the policy")


class HeldKey:
    """The operator holds SPACE (the real TerminalKeys reads the terminal)."""

    def __enter__(self):  # noqa: ANN204
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def poll(self) -> str | None:  # SPACE once per control step (the loop drains keys until None)
        self.held = not getattr(self, "held", False)
        return " " if self.held else None


def test_hardware_rollout_from_the_cli_limits_each_arm_by_its_own_mapping(
    tiny_run: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    sensapex_sdk: dict,
    fake_camera: type,
) -> None:
    """`magvla rollout --backend hardware` against the SDK fakes, the dead-man key held throughout: the right arm's
    mapping has a tight box and a slow speed, and every command to it stays inside them."""
    import yaml

    import cli.keys as cli_keys

    monkeypatch.setattr(cli_keys, "TerminalKeys", HeldKey)
    from magvla_model import hw_rollout

    envelopes, decays, loop = [], [], hw_rollout.control_loop

    def loop_spy(arms, camera, controller, limits, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        envelopes.append(limits.envelope_ticks)
        decays.append(kw["decay"])
        return loop(arms, camera, controller, limits, *a, **kw)

    monkeypatch.setattr(hw_rollout, "control_loop", loop_spy)
    rig = yaml.safe_load((Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml").read_text())
    rig["mapping"]["right"] |= {"workspace_min_ticks": [9990, 9990], "workspace_max_ticks": [10010, 10010]}
    rig["mapping"]["right"]["max_speed_ticks_s"] = 20  # 2 ticks per 0.1 s control step
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig))
    args = ["rollout", str(tiny_run), "--backend", "hardware", "--config", str(tmp_path / "rig.yaml")]
    options = ["--max-duration", "3", "--ensemble-decay", "0.3", "--state-envelope", "1e6"]  # room for a loaded CI
    result = runner.invoke(app, [*args, *options])
    assert result.exit_code == 0, result.output
    assert "ended by time" in result.output and decays == [0.3]
    stats = json.loads((tiny_run / "policy" / "stats.json").read_text())  # the envelope is the policy's range
    low, high = np.array(stats["state_min"]) - 1e6, np.array(stats["state_max"]) + 1e6  # (wide: the box decides)
    assert len(envelopes) == 1 and np.allclose(envelopes[0], [low, high])

    def targets(dev: int) -> np.ndarray:
        """Where each move sent the arm: gotos at rest, steps from the target while it moves (the SDK sends NaN
        for an axis already within 0.5 um)."""
        return sensapex_sdk[dev].targets_um(np.array([10000.0, 10000.0, 5000.0]))[:, :2]

    left, right = targets(1), targets(2)
    assert len(right) >= 5 and len(left) == len(right)
    assert ((right >= 9990 - 1e-6) & (right <= 10010 + 1e-6)).all()
    steps = np.linalg.norm(np.diff(np.vstack([[10000.0, 10000.0], right]), axis=0), axis=1)
    float32_ulp = float(np.spacing(np.float32(10010.0)))  # libum takes positions as C floats
    assert steps.max() <= 2.0 + 2 * float32_ulp
    assert np.linalg.norm(np.diff(np.vstack([[10000.0, 10000.0], left]), axis=0), axis=1).max() > 2.0  # left: its own


def test_a_state_envelope_needs_a_policy_that_kept_its_state_range(tiny_run: Path, tmp_path: Path) -> None:
    import shutil

    old = tmp_path / "OLD"
    shutil.copytree(tiny_run, old)
    stats = old / "policy" / "stats.json"
    kept = json.loads(stats.read_text())
    assert {"state_min", "state_max"} <= set(kept)  # what training saves now
    stats.write_text(json.dumps({k: v for k, v in kept.items() if k not in ("state_min", "state_max")}))
    result = runner.invoke(app, ["rollout", str(old), "--trials", "1", "--max-duration", "1", "--state-envelope", "0"])
    _one_line_error(result, "has no state range in its stats.json")


def test_the_hardware_path_refuses_a_state_envelope_without_a_range(
    tiny_run: Path, tmp_path: Path, sensapex_sdk: dict, fake_camera: type
) -> None:
    """Over the SDK stand-ins: the devices open, the policy loads, then one line and exit 2; nothing moved."""
    import shutil

    old = tmp_path / "OLD"
    shutil.copytree(tiny_run, old)
    stats = old / "policy" / "stats.json"
    kept = json.loads(stats.read_text())
    stats.write_text(json.dumps({k: v for k, v in kept.items() if k not in ("state_min", "state_max")}))
    config = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
    args = ["rollout", str(old), "--backend", "hardware", "--config", str(config), "--state-envelope", "0"]
    _one_line_error(runner.invoke(app, args), "has no state range in its stats.json")
    assert not any(sensapex_sdk[dev].commands(("goto_pos", "take_step")) for dev in (1, 2))


def test_hardware_rollout_names_a_missing_device_before_it_loads_a_policy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No uMp answers (the stand-in libum with no devices): the error names the device at once; the policy (a 7B
    one takes a minute to load) is never loaded, so the run folder is not even opened."""
    import cli.rollout as rollout_cli

    loads: list[Path] = []
    monkeypatch.setattr(rollout_cli, "_load", lambda run: loads.append(run))
    config = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
    args = ["rollout", str(tmp_path / "NO_RUN"), "--backend", "hardware", "--config", str(config)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and "Sensapex device 1 not found" in result.output, result.output
    assert loads == []


def test_help_of_the_policy_commands_loads_no_torch() -> None:
    """rollout and select take their options from RolloutConfig / SelectConfig, which live torch-free
    (magvla_model/rollout_config.py): --help answers without loading the model side."""
    code = (
        "import sys; from typer.testing import CliRunner; from cli.main import app; "
        "r = [CliRunner().invoke(app, [c, '--help']) for c in ('rollout', 'select')]; "
        "assert all(x.exit_code == 0 for x in r), [x.output for x in r]; "
        "assert '--execution' in r[0].output and '--ensemble-decay' in r[1].output; "
        "print(sorted(m for m in sys.modules if m in ('torch', 'transformers') or m.startswith('magvla_model.') "
        "and m.split('.')[1] in ('policy', 'runtime', 'rollout', 'select', 'control')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_rollout_options_are_rollout_configs_fields(tmp_path: Path) -> None:
    """Each value is checked once, by RolloutConfig: a bad one is its one line, exit 2, before a policy loads."""
    cases = {
        ("--task", "D"): "--task must be one of A, B, C, got 'D'",
        ("--jpeg-quality", "101"): "--jpeg-quality must be in 0..100",
        ("--ensemble-decay", "-1"): "--ensemble-decay must be >= 0",
        ("--state-envelope", "-2"): "--state-envelope must be >= 0 ticks",
        ("--trials", "0"): "--trials must be >= 1",
        ("--execution", "chunk", "--no-ensemble"): "--no-ensemble and --execution chunk contradict each other",
        ("--corrections", str(tmp_path / "RAW2"), "--first-seed", "9990"): "layouts 10000-19999 are the evaluation's",
    }
    for args, message in cases.items():
        result = runner.invoke(app, ["rollout", str(tmp_path / "NO_RUN"), *args])
        assert result.exit_code == 2 and message in result.output, (args, result.output)
        assert not (tmp_path / "RAW2").exists()


def test_hardware_rollout_with_corrections_records_a_clutch_takeover(
    tiny_run: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    sensapex_sdk: dict,
    openhaptics_sdk,  # noqa: ANN001
    fake_camera: type,
) -> None:
    """`magvla rollout --backend hardware --corrections RAW2` over the SDK stand-ins: the left clutch is held for a
    while, and the takeover lands in RAW2 as a hardware intervention episode, with the operator named."""
    import threading
    import time

    import cli.keys as cli_keys
    from magvla_data.record.reader import read_checked
    from magvla_data.record.session import Session

    # Timed from the control loop's start (loading the policy and connecting the stand-ins take seconds on a loaded
    # machine): the left clutch goes down 1.0 s in and stays down until the takeover's episode file exists (and at
    # least 1.0 s), then q comes once the episode has had time to end (release_s = 1 s after the release).
    started, stop = threading.Event(), threading.Event()
    released: list[float] = []

    def taken_over() -> bool:
        return bool(list((tmp_path / "RAW2").glob("episode_*.mcap")))

    class Keys:  # SPACE held, q once the episode is written
        def __enter__(self):  # noqa: ANN204
            self.t0 = time.monotonic()
            started.set()
            return self

        def __exit__(self, *exc: object) -> None:
            pass

        def poll(self) -> str | None:
            now = time.monotonic()
            if now - self.t0 > 25 or (released and now - released[0] > 2.0):
                return "q"
            self.held = not getattr(self, "held", False)
            return " " if self.held else None

    def hands() -> None:
        started.wait(60)
        t0 = time.monotonic()
        while not stop.is_set():
            t = time.monotonic() - t0
            down = not released and 1.0 <= t < 20 and (t < 2.0 or not taken_over())
            if not down and t >= 1.0 and not released:
                released.append(time.monotonic())
            openhaptics_sdk.set("Left Touch", [5.0 * max(0.0, t - 1.0), 0.0, 0.0], 1 if down else 0)
            time.sleep(0.002)

    monkeypatch.setattr(cli_keys, "TerminalKeys", Keys)
    # the stand-in's servo is a Python thread, which a loaded machine can starve past the 0.25 s lost-device
    # timeout (tested in tests/rig/test_touch.py); here the Touch devices must stay alive
    example = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
    config = tmp_path / "rig.yaml"
    config.write_text(example.read_text() + "haptic_timeout_s: 2.0\n")
    args = ["rollout", str(tiny_run), "--backend", "hardware", "--config", str(config), "--max-duration", "30"]
    mover = threading.Thread(target=hands, daemon=True)
    mover.start()
    try:
        result = runner.invoke(app, [*args, "--corrections", str(tmp_path / "RAW2"), "--operator", "ana"])
    finally:
        stop.set()
        mover.join()
    assert result.exit_code == 0, result.output
    assert "1 intervention episode(s) recorded" in result.output
    session = Session.open(tmp_path / "RAW2")
    (entry,) = session.episodes
    assert session.backend == "hardware" and entry.status == "complete" and entry.operator == "ana"
    episode = read_checked(session.path_of(entry), entry.frames, entry.status)
    assert episode.meta["intervention"] is True and episode.meta["takeover"]["arms"] == ["left"]
    assert episode.meta["takeover"]["policy"] == str(tiny_run)


def test_rollout_of_several_runs_is_a_seed_ensemble(tiny_run: Path, tmp_path: Path) -> None:
    import shutil

    once = ["--task", "B", "--trials", "1", "--max-duration", "1", "--json"]
    result = runner.invoke(app, ["rollout", str(tiny_run), str(tiny_run), *once])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["runs"] == [str(tiny_run), str(tiny_run)] and summary["inference_ms"]["count"] == 10
    other = tmp_path / "OTHER"  # the same weights, but trained (so it says) on larger frames
    shutil.copytree(tiny_run, other)
    config = other / "policy" / "config.json"
    saved = json.loads(config.read_text())
    saved["backbone"]["image_size"] = 84
    config.write_text(json.dumps(saved))
    result = runner.invoke(app, ["rollout", str(tiny_run), str(other), *once])
    _one_line_error(
        result, "policy 2 of the ensemble differs from policy 1 in its frame size (image_size): 84 against 56"
    )


def test_a_seed_ensemble_drives_the_rig_too(
    tiny_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sensapex_sdk: dict, fake_camera: type
) -> None:
    import cli.keys as cli_keys
    from magvla_model import hw_rollout

    monkeypatch.setattr(cli_keys, "TerminalKeys", HeldKey)
    controllers, loop = [], hw_rollout.control_loop

    def loop_spy(arms, camera, controller, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        controllers.append(controller)
        return loop(arms, camera, controller, *a, **kw)

    monkeypatch.setattr(hw_rollout, "control_loop", loop_spy)
    config = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
    args = ["rollout", str(tiny_run), str(tiny_run), "--backend", "hardware", "--config", str(config)]
    result = runner.invoke(app, [*args, "--max-duration", "1"])
    assert result.exit_code == 0, result.output
    assert len(controllers) == 1 and len(controllers[0].policies) == 2
    assert [c.misses for c in controllers[0].caches] == [controllers[0].caches[0].misses] * 2  # both saw every frame
    assert all(c.misses > 0 for c in controllers[0].caches) and sensapex_sdk[1].commands(("goto_pos", "take_step"))


@pytest.mark.parametrize("execution", ["chunk", "ensemble"])
def test_a_hardware_rollout_runs_on_a_simulated_rig_with_every_executor(
    tiny_run: Path, monkeypatch: pytest.MonkeyPatch, execution: str
) -> None:
    """`magvla rollout --backend hardware --config rig-simulated.yaml`: the rig's code path (open_rig, the wall-clock
    ControlLoop, the dead-man key) over the simulator's devices; chunk execution infers once per chunk there too."""
    import cli.keys as cli_keys
    from magvla_model import hw_rollout

    monkeypatch.setattr(cli_keys, "TerminalKeys", HeldKey)
    runs, loop = [], hw_rollout.control_loop

    def loop_spy(arms, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        start = np.concatenate([m.read().position_ticks[:2] for m in arms])
        result = loop(arms, *a, **kw)
        runs.append((result, np.concatenate([m.read().position_ticks[:2] for m in arms]) - start, kw["execution"]))
        return result

    monkeypatch.setattr(hw_rollout, "control_loop", loop_spy)
    config = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig-simulated.yaml"
    args = ["rollout", str(tiny_run), "--backend", "hardware", "--config", str(config), "--max-duration", "3"]
    result = runner.invoke(app, [*args, "--execution", execution])
    assert result.exit_code == 0, result.output
    ((ran, moved, used),) = runs
    # 30 steps in the 3 s on an idle machine; a loaded CI machine starved the wall-clock loop to 3: that it ran
    assert "ended by time" in result.output and used == execution and ran.commanded_steps >= 1
    assert np.abs(moved).max() > 0  # the policy moved the simulator's arms
    chunk = json.loads((tiny_run / "policy" / "config.json").read_text())["head"]["chunk"]
    if execution == "chunk":
        assert ran.inferences == -(-ran.steps // chunk)  # one inference per chunk
    else:
        assert ran.inferences == ran.steps


@pytest.mark.slow
@pytest.mark.realtime  # the policy's lead-in on the wall clock: a starved loop (1 s without a command) misses it
def test_a_clutch_takeover_on_the_simulated_rig_records_an_intervention_episode(
    tiny_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`magvla rollout --backend hardware --corrections RAW2` on the all-simulated rig: the scripted operator watches
    the (untrained) policy make no progress, presses both clutches, and the clutch handover records the takeover
    with the policy's lead-in, exactly as on the lab rig."""
    import yaml

    import cli.keys as cli_keys
    from magvla_data.record.reader import read_episode
    from magvla_data.record.session import Session
    from tests.record.keys import DeadManUntilTakeover

    monkeypatch.setattr(cli_keys, "TerminalKeys", DeadManUntilTakeover(tmp_path / "RAW2", deadline_s=40))
    example = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig-simulated.yaml"
    rig = yaml.safe_load(example.read_text())
    rig["simulator"] |= {"takeover_stall_s": 1.0}
    config = tmp_path / "rig.yaml"
    config.write_text(yaml.safe_dump(rig))
    args = ["rollout", str(tiny_run), "--backend", "hardware", "--config", str(config), "--max-duration", "45"]
    result = runner.invoke(app, [*args, "--corrections", str(tmp_path / "RAW2"), "--operator", "ana"])
    assert result.exit_code == 0, result.output
    assert "1 intervention episode(s) recorded" in result.output
    session = Session.open(tmp_path / "RAW2")
    (entry,) = session.episodes
    assert session.backend == "hardware" and entry.status == "complete" and entry.operator == "ana"
    episode = read_episode(session.path_of(entry))
    takeover = episode.meta["takeover"]
    assert (
        episode.meta["intervention"] and takeover["trigger"] == "clutch" and set(takeover["arms"]) <= {"left", "right"}
    )
    at_ns = episode.meta["start_host_ns"] + takeover["at_s"] * 1e9
    commands = [m["host_ns"] for m in episode.topics["/command/left"]]
    assert min(commands) < at_ns < max(commands)  # the policy's lead-in, then the operator's commands
    assert any(m["host_ns"] > at_ns for m in episode.topics["/haptic/left"]) and len(episode.frames) > 30
