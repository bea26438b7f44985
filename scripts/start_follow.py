"""How much of where an episode started is left in where it ended: for each row's test episodes,
the median miss, the share beyond a distance, and the least-squares slopes of the final x and y
on the initial x and y (0: the policy removes the start's offset; 1: it flies the same path
whatever the start). The figures of docs/findings.md's exp3 map study.

    python scripts/start_follow.py results/ablations/exp3-map/*/gru20
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd


def follow(row: Path, beyond_m: float) -> dict[str, float]:
    episodes = pd.read_csv(row / "episodes.csv.gz")
    miss = episodes["r_f_norm_m"]
    return {"median m": miss.median(), f"beyond {beyond_m:g} m %": 100.0 * (miss > beyond_m).mean(),
            "dxf/dx0": np.polyfit(episodes["r0_x"], episodes["r_f_x"], 1)[0],
            "dyf/dy0": np.polyfit(episodes["r0_y"], episodes["r_f_y"], 1)[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("rows", nargs="+", type=Path, help="result folders holding an episodes.csv.gz")
    parser.add_argument("--beyond", type=float, default=300.0, help="the distance for the share column [m]")
    args = parser.parse_args()
    for row in args.rows:
        if not (row / "episodes.csv.gz").is_file():
            parser.error(f"{row} has no episodes.csv.gz; give a row's result folder")
        figures = follow(row, args.beyond)
        print(str(row).ljust(70), "  ".join(f"{key} {value:6.2f}" for key, value in figures.items()))


if __name__ == "__main__":
    main()
