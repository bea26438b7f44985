"""Can the test starts be landed at all? DR/DV flown on the true state (no sensor, no filter) over
an experiment's 10,000 test episodes, for the experiments whose tables have no DR/DV row
(exp3*, exp6*: the paper compares none with sensor-output observations; docs/findings.md).

    python scripts/drdv_truth.py exp3-pointing [--episodes-of exp3-pointing/gru60 --beyond 20]

Prints the summary, and with --episodes-of how DR/DV ends the test episodes that row ends beyond
--beyond metres (the same seed and batch size give the same starts).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd
import torch

from gnc_meta import evaluation, experiments
from gnc_meta.common import layout
from gnc_meta.experiments.base import drdv_for
from gnc_meta.guidance.drdv import DrdvController

EPISODES = 10_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", help="a Mars sensor experiment (exp3, exp3-pointing, ...)")
    parser.add_argument("--episodes-of", help="EXPERIMENT/POLICY: a committed row whose far misses to look up")
    parser.add_argument("--beyond", type=float, default=20.0, help="a far miss is beyond this [m]")
    args = parser.parse_args()
    torch.set_num_threads(1)
    spec = experiments.get_variant(args.experiment)
    if spec.sim.asteroid is not None:
        raise SystemExit("error: drdv_truth flies the Mars DR/DV; the asteroid's needs its tuned gravity (exp5)")
    result = evaluation.evaluate(spec.sim, DrdvController(drdv_for(spec.sim)), EPISODES, 0)
    p, v = result.summary["position_m"], result.summary["velocity_mps"]
    print(f"{spec.name}, DR/DV on the true state: |r_f| {p['mean']:.2f} / {p['sigma']:.2f} / {p['max']:.2f} m, "
          f"|v_f| {v['mean']:.2f} / {v['sigma']:.2f} / {v['max']:.2f} m/s, outcomes {result.summary['outcomes']}")
    if args.episodes_of:
        name, _, row = args.episodes_of.partition("/")
        theirs = pd.read_csv(layout.seed_dir(Path("results"), name, row, 0) / layout.EPISODES_FILE)
        far = theirs.loc[theirs.r_f_norm_m > args.beyond, ["episode", "r_f_norm_m", "v_f_norm_mps"]]
        ours = result.episodes.set_index("episode").loc[far.episode, ["r_f_norm_m", "v_f_norm_mps", "outcome"]]
        print(f"the {len(far)} episodes {args.episodes_of} ends beyond {args.beyond:g} m, and DR/DV on them:")
        ours.columns = [f"{c}_drdv" for c in ours.columns]
        print(far.set_index("episode").join(ours).round(2).to_string())


if __name__ == "__main__":
    main()
