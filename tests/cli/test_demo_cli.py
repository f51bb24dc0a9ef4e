"""``magvla demo``: the chained pipeline and its report (quick sizes; ``make demo`` runs the full one)."""

from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


@pytest.mark.slow
def test_quick_demo_makes_every_artifact_and_a_report(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = runner.invoke(app, ["demo", "--out", str(out), "--quick"])
    assert result.exit_code == 0, result.output
    for rel in (
        "RAW/session.json",
        "DS/split.json",
        "RUN/policy/config.json",
        "RUN/loss.png",
        "eval/table.md",
        "eval/direction.png",
        "phase_timeline.png",
        "replay_test0.rrd",
        "rollout_A.json",
        "rollout_C.json",
    ):
        assert (out / rel).is_file(), rel
    report = (out / "report.md").read_text()
    for heading in ("## Data", "## Training", "## Offline metrics on the test split", "## Closed loop"):
        assert heading in report
    assert "| RMSE (overall) ↓ |" in report and "| A | 1 |" in report
    assert "![loss curve](RUN/loss.png)" in report and "![phase timeline](phase_timeline.png)" in report
    again = runner.invoke(app, ["demo", "--out", str(out), "--quick"])
    assert again.exit_code == 2 and "--overwrite" in again.output
