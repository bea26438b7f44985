"""scripts/study_table.py: one table for a study's rows, its figures from their files."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from cli_helpers import run_script

from gnc_meta import experiments
from gnc_meta.common import layout


def run(capsys, monkeypatch, *args):
    return run_script("study_table.py", capsys, monkeypatch, *args)


def write_row(row_dir: Path, miss_mean: float, batch_miss: float, noisy_mean: float | None = None) -> None:
    def summary(mean):
        stats = {"mean": mean, "sigma": 1.0, "max": 3 * mean, "min": 0.0}
        return {"episodes": 4, "position_m": stats, "velocity_mps": {**stats, "mean": 0.2},
                "outcomes": {"landed": 3, "timeout": 1, "diverged": 0, "glideslope": 0}}

    row_dir.mkdir(parents=True)
    (row_dir / layout.SUMMARY_FILE).write_text(json.dumps(summary(miss_mean)))
    if noisy_mean is not None:
        (row_dir / layout.TEST_NOISE_DIR).mkdir()
        (row_dir / layout.TEST_NOISE_DIR / layout.SUMMARY_FILE).write_text(json.dumps(summary(noisy_mean)))
    updates = 200  # the last 100 batches miss by batch_miss; explained variance 0.2 then 0.8
    pd.DataFrame({"update": range(1, updates + 1), "episodes": [30 * u for u in range(1, updates + 1)],
                  "r_mean": [1000.0] * 100 + [batch_miss] * 100,
                  "explained_variance": [0.2] * 100 + [0.8] * 100}).to_csv(row_dir / layout.CURVE_FILE, index=False)


@pytest.fixture
def names():
    with_paper = [name for name, spec in experiments.REGISTRY.items() if spec.paper]
    return with_paper[0], with_paper[1]


def test_a_study_table_reads_every_row_and_compares_with_the_baseline(tmp_path, names, capsys, monkeypatch):
    base, other = names
    write_row(tmp_path / base / "mlp", miss_mean=10.0, batch_miss=8.0, noisy_mean=6.0)
    write_row(tmp_path / other / "mlp", miss_mean=7.5, batch_miss=5.0)
    code, out, err = run(capsys, monkeypatch, tmp_path, "--baseline", base)
    assert code == 0, err
    lines = {line.split(" | ")[0].strip("| "): line for line in out.splitlines()[2:]}
    assert set(lines) == {base, other}
    assert "10.0 / 1.0 / 30.0" in lines[base] and "6.0 / 1.0 / 18.0" in lines[base]
    assert "| 8.0 |" in lines[base] and "| 0.80 |" in lines[base] and "| 75.0% |" in lines[base]
    assert "6,000" in lines[base]  # episodes trained: the curve's last row
    assert lines[other].rstrip(" |").endswith("-2.5") and "| -- |" in lines[other]  # no noisy test


def test_a_folder_that_is_not_a_study_is_refused_in_one_line(tmp_path, names, capsys, monkeypatch):
    for args in ((tmp_path / "missing",), (tmp_path,)):
        code, _, err = run(capsys, monkeypatch, *args)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
    (tmp_path / "mlp").mkdir()  # laid out POLICY/ rather than EXPERIMENT/POLICY/
    code, _, err = run(capsys, monkeypatch, tmp_path)
    assert code == 2 and "EXPERIMENT/POLICY" in err and len(err.strip().splitlines()) == 1, err
