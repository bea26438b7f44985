"""Where a row's results live under the results directory, and which training seeds exist.

    RESULTS_DIR/<experiment>/<policy>/            training seed 0 (the table's row)
    RESULTS_DIR/<experiment>/<policy>/seed<N>/    training seed N >= 1, the same files

Seed 0 keeps the top-level directory so that every result committed before seeds
existed is seed 0 where it stands; the other seeds sit inside their row, so a
row's seeds are listed, copied and deleted together. Every seed of a row is tested
on the same test episodes (the evaluation's own seed), so the spread across seeds
is the spread of training alone.
"""

from __future__ import annotations

import re
from pathlib import Path

SEED_PREFIX = "seed"
_SEED_DIR = re.compile(rf"{SEED_PREFIX}([1-9][0-9]*)")


def row_dir(results_dir: Path, experiment: str, policy: str) -> Path:
    return results_dir / experiment / policy


def seed_dir(results_dir: Path, experiment: str, policy: str, seed: int = 0) -> Path:
    """The directory of one training seed of a row."""
    row = row_dir(results_dir, experiment, policy)
    return row if seed == 0 else row / f"{SEED_PREFIX}{seed}"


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
