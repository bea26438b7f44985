"""Every path under the results directory, spelled once, and the one scanner of it.

    RESULTS_DIR/<experiment>/table.csv, table.tex, table_manifest.json, table_seeds.csv
    RESULTS_DIR/<experiment>/<policy>/            training seed 0 (the table's row)
    RESULTS_DIR/<experiment>/<policy>/seed<N>/    training seed N >= 1, the same files
    .../<policy>[/seed<N>]/test-noise/            the same test with the policy's exploration noise
    RESULTS_DIR/<experiment>/drdv/tuning.json     DR/DV's tuned nominal gravity (asteroid)
    RESULTS_DIR/report/index.html, index.md       the report of every experiment (gnc-meta report)

A row's directory holds what its stages wrote: training (policy.pt, checkpoint.pt,
learning_curve.csv, train_manifest.json), evaluation (episodes.csv.gz, summary.json,
manifest.json) and plots (learning_curve.png, trajectories.png). The test with exploration
noise (`evaluate --test-noise`) writes the same three evaluation files one level down, in
test-noise/: the same names, so every reader of an evaluation reads either, and the
deterministic test, the table's row, is never overwritten.

Seed 0 keeps the top-level directory so that every result committed before seeds
existed is seed 0 where it stands; the other seeds sit inside their row, so a
row's seeds are listed, copied and deleted together. Every seed of a row is tested
on the same test episodes (the evaluation's own seed), so the spread across seeds
is the spread of training alone.
"""

from __future__ import annotations

import re
from pathlib import Path

DEFAULT_RESULTS_DIR = Path("results")


def number_text(value: float) -> str:
    """A number as a name spells it (a variant's, so its results directory's; a generated
    map's file): short (%g) where that reads back as the same number, every digit where it
    would not (%g keeps six: seed 20190603 would read back as 20190600)."""
    short = f"{value:g}"
    if float(short) == value:
        return short
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def dir_option(results_dir: Path) -> str:
    """The --results-dir option a suggested command needs (none for the default), so that
    following a hint acts on the same results."""
    return "" if Path(results_dir) == DEFAULT_RESULTS_DIR else f" --results-dir {results_dir}"

# Training (gnc_meta.learning.train)
POLICY_FILE = "policy.pt"  # trained weights + observation scaler + contract
CHECKPOINT_FILE = "checkpoint.pt"  # the whole training state, for --resume
CURVE_FILE = "learning_curve.csv"  # one row per PPO update
TRAIN_MANIFEST_FILE = "train_manifest.json"
# Evaluation (gnc_meta.evaluation)
EPISODES_FILE = "episodes.csv.gz"  # one row per test episode
SUMMARY_FILE = "summary.json"  # what the tables read; written last, it marks a row as evaluated
MANIFEST_FILE = "manifest.json"  # the evaluation's configuration, code version and timings
# The summary key and episodes column, where the observed surface reports it (a shape model), of the
# terminal position's height above the real surface on its vertical, beside |r_f|
# (touchdown is z < 0, the plane through the target).
TOUCHDOWN_HEIGHT = "touchdown_height_m"
# Plots (gnc-meta plot)
CURVE_PLOT_FILE = "learning_curve.png"
TRAJECTORY_PLOT_FILE = "trajectories.png"
# DR/DV tuning (gnc-meta tune-drdv)
TUNING_FILE = "tuning.json"
# Tables (gnc-meta table)
TABLE_CSV_FILE = "table.csv"
TABLE_TEX_FILE = "table.tex"
SEED_TABLE_FILE = "table_seeds.csv"
TABLE_MANIFEST_FILE = "table_manifest.json"  # which summaries the tables came from
# The report (gnc-meta report): RESULTS_DIR/report/
REPORT_DIR = "report"
REPORT_HTML_FILE = "index.html"
REPORT_MARKDOWN_FILE = "index.md"

TEST_NOISE_DIR = "test-noise"  # evaluate --test-noise, inside a seed directory (test_dir)
SEED_PREFIX = "seed"
_SEED_DIR = re.compile(rf"{SEED_PREFIX}([1-9][0-9]*)")


def experiment_dir(results_dir: Path, experiment: str) -> Path:
    return results_dir / experiment


def row_dir(results_dir: Path, experiment: str, policy: str) -> Path:
    return experiment_dir(results_dir, experiment) / policy


def seed_dir(results_dir: Path, experiment: str, policy: str, seed: int = 0) -> Path:
    """The directory of one training seed of a row."""
    row = row_dir(results_dir, experiment, policy)
    return row if seed == 0 else row / f"{SEED_PREFIX}{seed}"


def test_dir(results_dir: Path, experiment: str, policy: str, seed: int = 0, noise: bool = False) -> Path:
    """Where the evaluation of one training seed goes: its seed directory (the deterministic
    test), or TEST_NOISE_DIR inside it (the test with the policy's exploration noise)."""
    row = seed_dir(results_dir, experiment, policy, seed)
    return row / TEST_NOISE_DIR if noise else row


def table_path(results_dir: Path, experiment: str, filename: str) -> Path:
    """One of the experiment's table files (TABLE_CSV_FILE, TABLE_TEX_FILE, SEED_TABLE_FILE)."""
    return experiment_dir(results_dir, experiment) / filename


def report_dir(results_dir: Path) -> Path:
    return results_dir / REPORT_DIR


def tuning_path(results_dir: Path, experiment: str) -> Path:
    return row_dir(results_dir, experiment, "drdv") / TUNING_FILE


def rows_with(results_dir: Path, experiment: str, filename: str) -> list[str]:
    """Names of the row directories of `experiment` whose seed 0 holds `filename`
    (policy.pt: trained rows; summary.json: evaluated rows), unsorted and unparsed:
    callers keep the names that are policies (gnc_meta.guidance.catalog)."""
    root = experiment_dir(results_dir, experiment)
    if not root.is_dir():
        return []
    return [sub.name for sub in root.iterdir() if (sub / filename).exists()]


def seeds_with(results_dir: Path, experiment: str, policy: str, filename: str) -> list[int]:
    """Training seeds of a row whose directory holds `filename` (policy.pt, summary.json ...)."""
    row = row_dir(results_dir, experiment, policy)
    seeds = [0] if (row / filename).exists() else []
    if row.is_dir():
        for sub in row.iterdir():
            match = _SEED_DIR.fullmatch(sub.name)
            if match and (sub / filename).exists():
                seeds.append(int(match.group(1)))
    return sorted(seeds)
