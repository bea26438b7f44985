"""Why an exp6 row's far misses fly away: its test episodes that end beyond --far metres, replayed
beside as many that land near, with the beams' readings at every navigation step
(docs/findings.md, exp6-authors).

    python scripts/exp6_runaways.py exp6-authors/gru20 [--far 100] [--near 40]

Prints, for both groups: how many beams read no return at the first step, when all five first
read none and whether any return comes back after, the mean thrust (N per axis) over the first
steps, and where the far ones start. A beam without a return reads the sensor's maximum range.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.controllers import load_controller
from gnc_meta.evaluation import trajectories
from gnc_meta.guidance.catalog import parse_policy

EPISODES = 10_000  # the committed test: its draws depend on the batch size


def replay(name: str, row: str, ids: list[int], seed: int = 0) -> tuple[pd.DataFrame, int]:
    """One row per (episode, navigation step): t, r, how many beams read no return, and the thrust
    of the step that follows; and the beam count."""
    spec = experiments.get_variant(name)
    controller = load_controller(spec, parse_policy(row), Path("results"), 0)
    steps = trajectories(spec.sim, controller, ids, seed, of=EPISODES, observations=True)
    thrust = ["thrust_x", "thrust_y", "thrust_z"]
    steps[thrust] = steps.groupby("episode")[thrust].shift(-1)  # the step taken from this state
    steps = steps[steps.obs_0.notna()].copy()  # an episode's last state: no observation, no step
    sensor = spec.sim.observation
    beams = sensor.beams.beams
    steps["no_return"] = (steps[[f"obs_{j}" for j in range(beams)]] >= sensor.max_range_m).sum(axis=1)
    return steps, beams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("row", help="EXPERIMENT/POLICY, e.g. exp6-authors/gru20 (training seed 0)")
    parser.add_argument("--far", type=float, default=100.0, help="a far miss is beyond this [m]")
    parser.add_argument("--near", type=int, default=40, help="how many near landings to replay beside them")
    args = parser.parse_args()
    torch.set_num_threads(1)
    name, _, row = args.row.partition("/")
    episodes = pd.read_csv(layout.seed_dir(Path("results"), name, row, 0) / layout.EPISODES_FILE)
    far = sorted(episodes.loc[episodes.r_f_norm_m >= args.far, "episode"])
    near = sorted(episodes.loc[episodes.r_f_norm_m < args.far, "episode"])[:args.near]
    steps, beams = replay(name, row, far + near)
    steps["far"] = steps.episode.isin(far)
    first = steps.groupby("episode").first()
    print(f"{args.row}: {len(far)} episodes end beyond {args.far:g} m; {len(near)} near ones beside them")
    print("beams without a return at the first step (columns), far / near (rows):")
    print(pd.crosstab(first.far.map({True: "far", False: "near"}), first.no_return).to_string())
    for label, group in (("far", steps[steps.far]), ("near", steps[~steps.far])):
        blind = group[group.no_return == beams]
        start = blind.groupby("episode").t_s.min()
        after = [(g.t_s >= start[e]) & (g.no_return < beams) for e, g in group.groupby("episode") if e in start.index]
        recovered = sum(bool(a.any()) for a in after)
        early = group[group.t_s <= 36.0].groupby("t_s")[["thrust_x", "thrust_y", "thrust_z"]].mean().round(2)
        print(f"{label}: {start.size} of {group.episode.nunique()} go blind (all {beams} beams), first at t = "
              f"{np.median(start) if start.size else float('nan'):.0f} s (median); {recovered} of them see the "
              f"asteroid again")
        print(f"{label}: mean thrust (N) over the first 36 s:\n{early.to_string()}")
    print("far starts (m):", first.loc[first.far, ["r_x", "r_y"]].describe().round(0).loc[["mean", "min", "max"]].to_string())


if __name__ == "__main__":
    main()
