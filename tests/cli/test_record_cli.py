import json
from pathlib import Path

from typer.testing import CliRunner

from cli.main import app
from magvla_data.record.session import Session

runner = CliRunner()


def test_record_sim_writes_episodes_and_a_json_summary(tmp_path: Path) -> None:
    out = tmp_path / "RAW"
    result = runner.invoke(
        app,
        [
            "record",
            "--backend",
            "sim",
            "--task",
            "A",
            "--episodes",
            "2",
            "--seed",
            "0",
            "--out",
            str(out),
            "--max-duration",
            "2",
            "--jpeg-quality",
            "50",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    episodes = json.loads(result.stdout)
    assert [e["status"] for e in episodes] == ["timeout", "timeout"]  # 2 s: ended by --max-duration
    assert [e["seed"] for e in episodes] == [0, 1]
    assert (out / "episode_000000.mcap").is_file() and (out / "episode_000001.mcap").is_file()


def test_recover_reports_nothing_to_do_then_recovers_a_cut_file(tmp_path: Path) -> None:
    out = tmp_path / "RAW"
    runner.invoke(app, ["record", "--out", str(out), "--max-duration", "2", "--jpeg-quality", "50"])
    result = runner.invoke(app, ["recover", str(out)])
    assert result.exit_code == 0 and "nothing to recover" in result.stdout
    session = Session.open(out)
    path = session.path_of(session.episodes[0])
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    session.episodes[0].status = "recording"
    session.save()
    result = runner.invoke(app, ["recover", str(out), "--json"])
    assert result.exit_code == 0, result.output
    recovered = json.loads(result.stdout)
    assert len(recovered) == 1 and recovered[0]["status"] == "recovered" and recovered[0]["frames"] > 0


def test_record_bad_input_gives_one_line_and_exit_2(tmp_path: Path) -> None:
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "x.txt").write_text("x")
    cases = [
        (["record", "--out", str(tmp_path / "r"), "--task", "Z"], "task must be one of A, B, C, got 'Z'"),
        (["record", "--out", str(tmp_path / "r"), "--episodes", "0"], "episodes must be >= 1"),
        (["record", "--out", str(tmp_path / "foreign")], "has no session.json"),
        (["record", "--out", str(tmp_path / "r"), "--inject-fault", "meteor@1"], "unknown fault"),
        (["record", "--backend", "hardware", "--out", str(tmp_path / "r")], "needs --config"),
        (["recover", str(tmp_path / "nowhere")], "no recording session here"),
    ]
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and message in lines[0], (args, result.stderr)


def test_disk_full_is_one_clear_line(tmp_path: Path) -> None:
    out = tmp_path / "RAW"
    result = runner.invoke(
        app,
        [
            "record",
            "--out",
            str(out),
            "--episodes",
            "2",
            "--max-duration",
            "2",
            "--jpeg-quality",
            "50",
            "--inject-fault",
            "disk_full@1/1",
        ],
    )
    assert result.exit_code == 1
    assert "disk full; the session stopped, earlier episodes are intact" in result.stderr
    assert "Traceback" not in result.output


def test_both_rigs_get_the_recording_options_each_with_its_own_defaults(tmp_path: Path, monkeypatch) -> None:
    """One set of options for both backends: the lab rig's session runs until q and its operator is "unknown"
    unless given, the simulated rig records one episode of the "scripted" operator; an option only the simulator
    has is refused on the lab rig, named, before any device opens."""
    import cli.record_hardware
    from magvla_data.record.session import Session
    from magvla_data.record.sim_recorder import SimRecordConfig

    asked = []

    def record_hardware(path, out, cfg, live, simulated_clock) -> None:  # noqa: ANN001 - the rig's part, not run
        asked.append(cfg)
        Session.open(out, backend="hardware").close()

    monkeypatch.setattr(cli.record_hardware, "record_hardware", record_hardware)
    rig = ["record", "--backend", "hardware", "--config", "rig.yaml", "--out", str(tmp_path / "RAW")]
    assert runner.invoke(app, [*rig, "--task", "B"]).exit_code == 0
    assert runner.invoke(app, [*rig, "--episodes", "3", "--operator", "ana", "--max-duration", "90"]).exit_code == 0
    assert [(c.task, c.episodes, c.operator_name, c.max_duration_s) for c in asked] == [
        ("B", None, "unknown", 60.0),
        ("A", 3, "ana", 90.0),
    ]
    assert (SimRecordConfig().episode_count, SimRecordConfig().operator_name) == (1, "scripted")
    for option in (["--seed", "3"], ["--realtime"], ["--inject-fault", "camera_stall@1"], ["--style", "steady"]):
        result = runner.invoke(app, [*rig, *option])
        assert result.exit_code == 2 and f"{option[0]} is for --backend sim" in result.stderr, result.output
    assert len(asked) == 2
    result = runner.invoke(app, ["record", "--clock", "simulated", "--out", str(tmp_path / "SIM")])
    assert result.exit_code == 2 and "--clock is for --backend hardware" in result.stderr, result.output


def test_a_simulated_rig_config_records_on_a_simulated_clock(tmp_path: Path) -> None:
    """``--clock simulated`` over rig-simulated.yaml: the hardware recorder's loop in simulated time (no device is
    real: nothing waits on the wall), one episode per scene from the config's seed, the session's table printed;
    refused, in one line, for a rig config with a real device and without --episodes."""
    examples = Path(__file__).resolve().parents[2] / "docs" / "examples"
    rig = ["record", "--backend", "hardware", "--clock", "simulated", "--config"]
    out = tmp_path / "RAW"
    result = runner.invoke(app, [*rig, str(examples / "rig-simulated.yaml"), "--episodes", "1", "--out", str(out),
                                 "--json"])  # fmt: skip
    assert result.exit_code == 0, result.output
    [episode] = json.loads(result.stdout)
    assert episode["status"] == "complete" and episode["seed"] == 0 and episode["frames"] > 300
    for config, extra, message in [
        (examples / "rig.yaml", ["--episodes", "1"], "rig.yaml: a stepped clock needs a rig whose every device"),
        (examples / "rig-simulated.yaml", [], "give --episodes"),
    ]:
        result = runner.invoke(app, [*rig, str(config), *extra, "--out", str(tmp_path / "other")])
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.output
