"""How many test starts see no asteroid: the beams that miss the shape model at the first step
of each experiment's 10,000 test episodes, and a row's miss by that count (docs/findings.md, exp6).

    python scripts/exp6_blind_starts.py [EXPERIMENT ...] [--rows exp6/gru60 exp6/mlp] [--seed 0]

A missing beam reads the sensor's maximum range (2,000 m) and Doppler 0. The episodes are the
evaluation's (the same seed and batch size give the same draws), so a row's episodes.csv.gz lines
up with them episode by episode.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.sim.lander import LanderSim

EPISODES = 10_000


def missing_beams(name: str, seed: int) -> tuple[np.ndarray, int]:
    """(episodes,) the number of beams without a return at the first step, and the beam count."""
    spec = experiments.get_variant(name)
    sensor = spec.sim.observation
    sim = LanderSim(spec.sim, EPISODES, torch.Generator().manual_seed(seed))
    ranges = sim.observe().vector[:, : sensor.beams.beams].numpy()
    return (ranges >= sensor.max_range_m).sum(axis=1), sensor.beams.beams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiments", nargs="*", default=["exp6", "exp6-authors"])
    parser.add_argument("--rows", nargs="*", default=["exp6/gru60", "exp6/mlp"],
                        help="EXPERIMENT/POLICY rows under --results-dir whose miss is split by the count")
    parser.add_argument("--results-dir", type=Path, default=layout.DEFAULT_RESULTS_DIR)
    parser.add_argument("--seed", type=int, default=0, help="the test seed (evaluate's default: 0)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    counts = {}
    for name in args.experiments:
        counts[name] = missing_beams(name, args.seed)
        missing, beams = counts[name]
        print(f"{name}: starts by beams without a return at the first step (0, 1, ...):",
              np.bincount(missing, minlength=beams + 1).tolist())
    for row in args.rows:
        name = row.split("/")[0]
        if name not in counts:
            counts[name] = missing_beams(name, args.seed)
        missing, beams = counts[name]
        miss = pd.read_csv(args.results_dir / row / layout.EPISODES_FILE)["r_f_norm_m"].to_numpy()
        blind = missing == beams
        print(f"{row}: all beams missing at the start: {blind.sum()} episodes, miss mean {miss[blind].mean():.1f} m, "
              f"max {miss[blind].max():.0f} m; the others: mean {miss[~blind].mean():.1f} m, max {miss[~blind].max():.0f} m")


if __name__ == "__main__":
    main()
