"""The paper's tables and charts (tables.py) of metrics computed on a hand-made case."""

from pathlib import Path

import numpy as np
from PIL import Image

from magvla_model.metrics import all_metrics
from magvla_model.tables import direction_chart, markdown_table
from tests.model.test_metrics import _case


def test_table_has_the_paper_rows_and_bolds_the_best() -> None:
    pred, true, valid, phase = _case()
    a = all_metrics(pred, true, valid, phase, phase)
    b = all_metrics(pred * 2, true, valid, phase, 1 - phase)
    table = markdown_table({"ACT": a, "Flow": b})
    lines = table.splitlines()
    assert lines[0] == "| Metric | ACT | Flow |"
    assert any(line.startswith("| RMSE (overall) ↓ | **") for line in lines)
    assert "| Phase Acc. (overall) ↑ | **100.00%** | 0.00% |" in lines
    assert [line.split(" |")[0] for line in lines[2:11]] == [
        "| RMSE (overall) ↓",
        "| RMSE (approach) ↓",
        "| RMSE (transport) ↓",
        "| Endpoint mean ↓",
        "| Endpoint median ↓",
        "| RMSE ($x_L$) ↓",
        "| RMSE ($y_L$) ↓",
        "| RMSE ($x_R$) ↓",
        "| RMSE ($y_R$) ↓",
    ]


def test_a_missing_metric_reads_n_a_and_no_run_is_bold_alone() -> None:
    pred, true, valid, phase = _case()
    only = all_metrics(pred, true, valid, phase, phase) | {"rmse_transport": float("nan")}
    lines = markdown_table({"ACT": only}, phase=False, direction=False).splitlines()
    assert "| RMSE (transport) ↓ | n/a |" in lines
    assert not any("**" in line for line in lines)  # a single run has nothing to beat
    assert not any(line.startswith("| Phase Acc.") or line.startswith("| Direction") for line in lines)


def test_direction_chart_is_a_png(tmp_path: Path) -> None:
    pred, true, valid, phase = _case()
    runs = {"ACT": all_metrics(pred, true, valid, phase, phase), "MLP": all_metrics(-pred, true, valid, phase, phase)}
    direction_chart(runs, str(tmp_path / "direction.png"))
    image = Image.open(tmp_path / "direction.png")
    assert image.format == "PNG" and image.size == (960, 384)  # 8 x 3.2 in at 120 dpi
    assert len(np.unique(np.asarray(image.convert("RGB")).reshape(-1, 3), axis=0)) > 10  # bars drawn, not blank
