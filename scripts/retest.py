"""Fly committed policies on a changed test problem: the rows of an experiment, as trained and
committed, tested on the 10,000 test episodes of one of its variants (the same starts; only
the changed physics differs), to see what a definition changes without retraining.

    python scripts/retest.py exp1@thrust_min=4000 mlp gru20 gru60 [--seeds 0,1,2]

The policies come from results/<experiment>/ (the part of the name before "@"). Each seed's
policy.pt and train_manifest.json are copied beside its evaluation into
results/ablations/retest/<variant>/<policy>[/seed<N>]/, so that the folder holds everything
its numbers came from; the manifest records where the policy was trained ("trained_on").
A table of them: `python scripts/study_table.py results/ablations/retest`.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import torch

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.common.errors import UserError
from gnc_meta.controllers import load_controller
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.pipeline import stages


def retest(variant_name: str, policies: list[str], seeds: list[int], results_dir: Path, out_dir: Path,
           episodes: int = 10_000) -> None:
    """Evaluate each (policy, seed) of the variant's base experiment on the variant's test
    episodes, printing a line for each."""
    variant = experiments.get_variant(variant_name)
    base_name = variant_name.partition("@")[0]
    if base_name == variant.name:
        raise UserError(f"{variant_name!r} changes nothing; name a variant, e.g. {base_name}@key=value")
    base = experiments.get(base_name)
    if episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {episodes}")
    stages.check_before_work(variant, episodes)  # memory, terrain or shape model: before any folder
    for name in policies:
        pid = parse_policy(name)
        if not pid.learned:
            raise UserError(f"{name} is not a trained policy; retest flies mlp or gru<T> rows")
        for seed in seeds:
            controller = load_controller(base, pid, results_dir, seed)  # checks it is the base's finished row
            source = layout.seed_dir(results_dir, base.name, pid.name, seed)
            target = layout.seed_dir(out_dir, variant.name, pid.name, seed)
            target.mkdir(parents=True, exist_ok=True)
            for file in (layout.POLICY_FILE, layout.TRAIN_MANIFEST_FILE):
                if (source / file).exists():
                    shutil.copy2(source / file, target / file)
            ev = stages.evaluate_row(variant, pid, episodes, 0, out_dir, controller=controller, train_seed=seed,
                                     extra={"trained_on": base.name, "policy_source": str(source)})
            p, v = ev.summary["position_m"], ev.summary["velocity_mps"]
            print(f"{variant.name} {pid.name} seed {seed}: |r_f| {p['mean']:.2f} / {p['sigma']:.2f} / {p['max']:.2f} m, "
                  f"|v_f| {v['mean']:.3f} / {v['sigma']:.3f} / {v['max']:.2f} m/s, "
                  f"within limits {ev.summary['success_rate']:.2%}", flush=True)


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = sorted({int(s) for s in text.split(",")})
    except ValueError:
        raise UserError(f"--seeds takes training seeds separated by commas (e.g. 0,1,2), got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise UserError(f"training seeds are 0 or more, got {text!r}")
    return seeds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("variant", help="EXPERIMENT@key=value[,key=value]: the test problem")
    parser.add_argument("policies", nargs="+", help="mlp or gru<T>")
    parser.add_argument("--seeds", default="0", help="training seeds, e.g. 0,1,2 (default: 0)")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    parser.add_argument("--out-dir", type=Path, default=Path("results") / "ablations" / "retest")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as the committed evaluations: the numbers do not depend on the load
    try:
        retest(args.variant, args.policies, parse_seeds(args.seeds), args.results_dir, args.out_dir, args.episodes)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
