"""Train-config ablations on a paper experiment, outside the paper's tables.

    python scripts/ablate.py NAME POLICY key=value [key=value ...] [--experiment exp1] [--authors-training]

trains POLICY (mlp, gruT) on the experiment with TrainConfig fields overridden
(e.g. scale_streams=false, log_var_lr_scale=6) and, with --authors-training, on the
authors' training distribution (gnc_meta.experiments.mars.authors_training_sim) instead
of the paper's, resuming if a checkpoint exists, then
evaluates it on the paper's 10,000 test episodes. Everything goes to
results/ablations/NAME/POLICY/ with the usual manifests (the overrides are recorded).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.pipeline import stages


def parse_value(text: str):
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):  # integer fields (episodes_per_update, unroll_steps) stay integers
        try:
            return kind(text)
        except ValueError:
            pass
    return text  # a named choice (gru_init=per_gate)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name")
    parser.add_argument("policy")
    parser.add_argument("overrides", nargs="*", help="TrainConfig field=value")
    parser.add_argument("--experiment", default="exp1")
    parser.add_argument("--authors-training", action="store_true",
                        help="train on the authors' Mars distribution (Isp 210 s, exp1 T_min 4000 N, "
                             "disturbance +-0.186 m/s^2, mass +-5 %%); test on the paper's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--results-dir", type=Path, default=Path("results") / "ablations")
    args = parser.parse_args()
    torch.set_num_threads(1)
    overrides = dict(item.split("=", 1) for item in args.overrides)
    overrides = {key: parse_value(value) for key, value in overrides.items()}
    spec = dataclasses.replace(experiments.get(args.experiment), name=args.name)
    if args.authors_training:
        from gnc_meta.experiments.mars import authors_training_sim

        spec = dataclasses.replace(spec, train_sim=authors_training_sim(spec.training_sim))
    pid = parse_policy(args.policy)
    resume = (layout.seed_dir(args.results_dir, args.name, pid.name, args.seed) / layout.CHECKPOINT_FILE).exists()
    stages.train_row(spec, pid, args.seed, args.results_dir, resume=resume, **overrides)
    ev = stages.evaluate_row(spec, pid, 10_000, 0, args.results_dir, train_seed=args.seed,
                             extra={"base_experiment": args.experiment, "overrides": overrides,
                                    "authors_training": args.authors_training})
    print(ev.summary["position_m"], ev.summary["velocity_mps"], ev.summary["success_rate"])


if __name__ == "__main__":
    main()
