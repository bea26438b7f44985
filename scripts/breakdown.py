"""Terminal statistics of committed test episodes, binned by one episode column.

    python scripts/breakdown.py mars-gravity env_accel_z --bins -4.2 -3 -1 1 3 4.2

reads results/EXPERIMENT/POLICY/episodes.csv.gz for every policy evaluated there and
prints, per bin, the mean |r_f| (m), mean |v_f| (m/s) and the share of episodes that
landed within the limits. Useful to see which episode parameter a policy fails on
(for example the per-episode gravity of mars-gravity, env_accel_z = g_z + a_env_z).
"""

from __future__ import annotations

import argparse
import math
import sys
import zlib
from pathlib import Path

import pandas as pd

from gnc_meta.common import layout
from gnc_meta.common.layout import EPISODES_FILE
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.reporting import tables

NEEDED = ("r_f_norm_m", "v_f_norm_mps", "success")  # the columns every bin reports


def fail(message: str) -> None:
    """The CLI's contract: one line on stderr, exit code 2."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def read_episodes(path: Path) -> pd.DataFrame:
    try:
        episodes = pd.read_csv(path)
    except (OSError, EOFError, zlib.error, UnicodeDecodeError, ValueError) as exc:  # truncated or not gzip
        fail(f"cannot read {path} ({exc}); evaluate the policy again (gnc-meta evaluate)")
    missing = [c for c in NEEDED if c not in episodes]
    if missing:
        fail(f"{path} lacks column(s) {', '.join(missing)}; evaluate the policy again (gnc-meta evaluate)")
    return episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment")
    parser.add_argument("column", help="a column of episodes.csv.gz, e.g. env_accel_z or mass0_kg")
    parser.add_argument("--bins", type=float, nargs="+", required=True, help="bin edges")
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    args = parser.parse_args()
    bins = args.bins
    if len(bins) < 2 or not all(math.isfinite(b) for b in bins) or any(a >= b for a, b in zip(bins, bins[1:])):
        fail(f"--bins must be at least two finite, strictly increasing edges, got {' '.join(f'{b:g}' for b in bins)}")
    policies = tables.evaluated_policies(args.results_dir, args.experiment)
    files = [layout.row_dir(args.results_dir, args.experiment, name) / EPISODES_FILE for name in policies]
    if not files:
        fail(f"no evaluated policies under {args.results_dir / args.experiment}; "
             f"run gnc-meta evaluate {args.experiment} first")
    rows = []
    for path in files:
        episodes = read_episodes(path)
        if args.column not in episodes:
            fail(f"{path} has no column {args.column!r}; columns: {', '.join(episodes.columns)}")
        if not pd.api.types.is_numeric_dtype(episodes[args.column]):
            fail(f"column {args.column!r} of {path} is not numeric; bin a numeric column such as mass0_kg")
        groups = episodes.groupby(pd.cut(episodes[args.column], bins), observed=True)
        for interval, group in groups:
            rows.append({"policy": parse_policy(path.parent.name).label, args.column: str(interval),
                         "episodes": len(group), "r_f_m": group["r_f_norm_m"].mean(),
                         "v_f_mps": group["v_f_norm_mps"].mean(), "success_%": 100 * group["success"].mean()})
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda x: f"{x:.2f}"))


if __name__ == "__main__":
    main()
