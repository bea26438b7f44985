"""Where a policy's touchdown offset builds up: the lateral state at given altitudes.

    python scripts/descent_profile.py exp1 gru60 --episodes 300

flies the first EPISODES of the experiment's 10,000 test episodes with the committed policy
(results/EXPERIMENT/POLICY/policy.pt; `drdv` for DR/DV) and prints, as the lander first
descends through each altitude and at touchdown, the mean and spread of its downrange and
crossrange position, its mean distance from the target's vertical, and its mean lateral
velocity, its mean vertical velocity and its mean error against the shaping field's target
velocity |v - v_targ| (what the tracking penalty charges, 0.01 per m/s and step). The Mars
shaping field aims at 15 m above the target and is vertical below it (paper, eq. vtarg1c), so
a row at 15 m near zero and a larger one at touchdown says the offset is made in the last 15 m.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from gnc_meta import experiments
from gnc_meta.common.errors import UserError


def fail(message: str) -> None:
    """The CLI's contract: one line on stderr, exit code 2."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def tracking_error(paths: pd.DataFrame, field) -> np.ndarray:
    """|v - v_targ| (m/s) of each row of `paths` under the shaping field `field` (a
    sim.spec.ShapingField); v_o is the field's fixed speed, or else the episode's speed at its
    first step (the paper's v_o, as gnc_meta.sim.state.derive sets it)."""
    import torch

    from gnc_meta.sim.shaping import target_velocity

    first = paths.sort_values(["episode", "t_s"], kind="stable").groupby("episode").head(1).set_index("episode")
    v0 = np.sqrt((first[["v_x", "v_y", "v_z"]] ** 2).sum(axis=1)).loc[paths.episode].to_numpy()
    if field.v0_mps is not None:
        v0 = np.full_like(v0, field.v0_mps)
    r = torch.tensor(paths[["r_x", "r_y", "r_z"]].to_numpy())
    v = torch.tensor(paths[["v_x", "v_y", "v_z"]].to_numpy())
    v_targ, _ = target_velocity(r, v, torch.tensor(v0), field)
    return (v - v_targ).norm(dim=-1).numpy()


def profile(paths: pd.DataFrame, altitudes: list[float], field=None) -> pd.DataFrame:
    """Per altitude (and "touchdown"): mean / sd of x and y, mean horizontal distance, mean vx, vy,
    vz over the episodes of `paths` (evaluation.trajectories' table), each taken at the first
    navigation step below that altitude; with a shaping `field`, also the mean |v - v_targ|."""
    if field is not None:
        paths = paths.assign(tracking_mps=tracking_error(paths, field))
    rows = []
    ordered = paths.sort_values(["episode", "t_s"], kind="stable")
    last = ordered.groupby("episode").tail(1)
    picks = [(f"{h:g} m", ordered[ordered.r_z < h].groupby("episode").head(1)) for h in altitudes]
    for label, at in picks + [("touchdown", last)]:
        rows.append({"altitude": label, "episodes": len(at),
                     "x_mean_m": at.r_x.mean(), "x_sd_m": at.r_x.std(ddof=1),
                     "y_mean_m": at.r_y.mean(), "y_sd_m": at.r_y.std(ddof=1),
                     "horizontal_m": np.hypot(at.r_x, at.r_y).mean(),
                     "vx_mps": at.v_x.mean(), "vy_mps": at.v_y.mean(), "vz_mps": at.v_z.mean(),
                     **({"tracking_mps": at.tracking_mps.mean()} if field is not None else {})})
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment")
    parser.add_argument("policy", help="a committed row, e.g. gru60, mlp or drdv")
    parser.add_argument("--episodes", type=int, default=300, help="the first this many test episodes")
    parser.add_argument("--altitudes", type=float, nargs="+", default=[100, 50, 30, 15, 5])
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    args = parser.parse_args()
    try:
        import torch

        from gnc_meta import evaluation
        from gnc_meta.controllers import load_controller
        from gnc_meta.guidance.catalog import parse_policy
        from gnc_meta.pipeline import plan

        torch.set_num_threads(1)
        exp = experiments.get(args.experiment)
        if not 1 <= args.episodes <= plan.TEST_EPISODES:
            raise UserError(f"--episodes must be between 1 and {plan.TEST_EPISODES:,}, got {args.episodes}")
        controller = load_controller(exp, parse_policy(args.policy), args.results_dir, 0)
        paths = evaluation.trajectories(exp.sim, controller, args.episodes, plan.TEST_SEED,
                                        of=plan.TEST_EPISODES)
    except UserError as err:
        fail(str(err))
    table = profile(paths, sorted(args.altitudes, reverse=True), exp.sim.shaping)
    print(f"{args.experiment} {args.policy}, test episodes 0 to {args.episodes - 1}")
    print(table.to_string(index=False, float_format=lambda v: f"{v:+.3f}"))


if __name__ == "__main__":
    main()
