import json
import shutil
from pathlib import Path

from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


def test_label_phases_json_summary_has_accuracy_per_task_and_switch_error(sim_raw: Path, tmp_path: Path) -> None:
    raw = shutil.copytree(sim_raw, tmp_path / "RAW")  # it rewrites the sidecars: on a copy of the shared session
    result = runner.invoke(app, ["label-phases", str(raw), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["frame_accuracy"] >= 0.98
    assert set(summary["frame_accuracy_per_task"]) == {"A", "B", "C"}
    assert summary["switch_time_error_s"]["median"] <= 0.3
    assert len(summary["episodes"]) == 4 and "low_confidence" in summary


def test_label_phases_bad_input(tmp_path: Path) -> None:
    result = runner.invoke(app, ["label-phases", str(tmp_path)])
    assert result.exit_code == 2
    assert "not a recording session" in result.stderr and len(result.stderr.strip().splitlines()) == 1
