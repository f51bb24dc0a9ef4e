import json
from pathlib import Path

import av
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


def test_help_explains_the_tool_and_lists_only_real_commands() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "microrobot" in result.output and "sim" in result.output
    result = runner.invoke(app, ["sim", "preview", "--help"])
    assert result.exit_code == 0
    assert "scripted operator" in result.output


def test_preview_writes_a_video_and_a_json_summary(tmp_path: Path) -> None:
    out = tmp_path / "preview.mp4"
    result = runner.invoke(
        app, ["sim", "preview", "--task", "B", "--seed", "3", "--out", str(out), "--json", "--max-duration", "4"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    for key in (
        "task",
        "seed",
        "approach_success",
        "transport_success",
        "approach_time_s",
        "transport_time_s",
        "duration_s",
        "frames",
    ):
        assert key in summary
    assert summary["task"] == "B" and summary["seed"] == 3
    with av.open(str(out)) as container:
        stream = container.streams.video[0]
        frames = sum(1 for _ in container.decode(stream))
        assert (stream.codec_context.width, stream.codec_context.height) == (1280, 960)
    assert frames == summary["frames"] == 120
    assert not list(tmp_path.glob(".*partial"))


def test_preview_rejects_bad_input_with_one_line_and_exit_2(tmp_path: Path) -> None:
    cases = [
        (["--task", "D"], "--task must be one of A, B, C, got 'D'"),
        (["--out", str(tmp_path / "x.avi")], "x.avi"),
        (["--out", str(tmp_path / "missing" / "x.mp4")], "does not exist"),
        (["--style", "sloppy", "--out", str(tmp_path / "y.mp4")], "unknown operator style"),
    ]
    for args, message in cases:
        result = runner.invoke(app, ["sim", "preview", *args])
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and message in lines[0], (args, result.stderr)
        assert "Traceback" not in result.output
    assert not list(tmp_path.glob("*.mp4")) and not list(tmp_path.glob(".*partial"))


def test_unwritable_output_names_the_file() -> None:
    result = runner.invoke(app, ["sim", "preview", "--out", "/proc/nope.mp4", "--max-duration", "1"])
    assert result.exit_code == 2
    assert result.stderr.strip() == "magvla: error: /proc/nope.mp4: No such file or directory"
