"""scripts/exp1_corner_mass.py: the misses of every seed of a row, drawn over the test starts."""

from __future__ import annotations

import pandas as pd
from cli_helpers import run_script

from gnc_meta.common import layout


def write_episodes(path, misses):
    path.mkdir(parents=True, exist_ok=True)
    pd.DataFrame({"mass0_kg": [1900.0, 2150.0, 2190.0], "v0_x": [-20.0, -68.0, -69.0],
                  "r_f_norm_m": misses}).to_csv(path / layout.EPISODES_FILE, index=False)


def test_every_seed_with_an_evaluation_is_drawn(tmp_path, capsys, monkeypatch):
    row = tmp_path / "results" / "exp1" / "gru60"
    write_episodes(row, [0.2, 300.0, 0.3])
    write_episodes(row / f"{layout.SEED_PREFIX}2", [0.2, 250.0, 400.0])
    (row / f"{layout.SEED_PREFIX}1").mkdir()  # a seed still training: no evaluation, not drawn
    out = tmp_path / "fig.png"
    code, stdout, err = run_script("exp1_corner_mass.py", capsys, monkeypatch, "exp1/gru60",
                                   "--results-dir", tmp_path / "results", "--out", out)
    assert code == 0, err
    assert out.stat().st_size > 1000 and str(out) in stdout
    import runpy
    from pathlib import Path

    script = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / "exp1_corner_mass.py"))
    assert [d.name for d in script["seed_dirs"](row)] == ["gru60", f"{layout.SEED_PREFIX}2"]
