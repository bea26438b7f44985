"""Find committed trainings in git history that `gnc-meta reproduce` would train now, and put
them back instead of retraining them.

    python scripts/restore_trainings.py EXPERIMENT ... [--seeds 0-2] [--restore]

For each learned row and training seed of the experiments, whose training on disk is not what
the plan would train now (`plan.training_state`: "run" or "redo"), this walks the git history
of the row's train_manifest.json and takes the newest committed version whose identity is the one the plan
would train (`train.same_run`, the check `gnc-meta train` applies before skipping) and whose
checkpoint and policy were committed with it. With --restore it writes that commit's training
files into the row's directory (the row's summary is then stale: evaluate it again); without,
it only lists what it found.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

from gnc_meta import experiments
from gnc_meta.common import io, layout
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.learning.train import CHECKPOINT_FILE, run_identity, same_run
from gnc_meta.pipeline.plan import Step, parse_seeds, train_config, training_state

TRAINING_FILES = (layout.TRAIN_MANIFEST_FILE, CHECKPOINT_FILE, layout.POLICY_FILE, layout.CURVE_FILE)


def git(*args: str) -> bytes:
    return subprocess.run(["git", *args], check=True, capture_output=True).stdout


def committed(commit: str, path: Path) -> bytes | None:
    try:
        return git("show", f"{commit}:{path.as_posix()}")
    except subprocess.CalledProcessError:
        return None


def find(results_dir: Path, experiment: str, policy: str, seed: int) -> tuple[str, Path] | None:
    """(commit, directory) of the newest committed training of the row with the identity wanted now."""
    spec = experiments.get_variant(experiment)
    pid = parse_policy(policy)
    wanted = run_identity(spec, pid, train_config(Step("train", experiment, policy, seed)), seed)
    directory = layout.seed_dir(results_dir, experiment, policy, seed)
    manifest_path = directory / layout.TRAIN_MANIFEST_FILE
    for commit in git("log", "--all", "--format=%H", "--", manifest_path.as_posix()).decode().split():
        text = committed(commit, manifest_path)
        if text is None:
            continue
        manifest = json.loads(text)
        saved = {k: manifest.get(k) for k in ("experiment", "policy", "seed", "train", "sim")}
        if None in saved.values() or not same_run(saved, wanted, ignore_budget=False):
            continue
        if all(committed(commit, directory / name) is not None for name in TRAINING_FILES):
            return commit, directory
    return None


def restore(results_dir: Path, experiment: str, policy: str, seed: int, commit: str, source: Path) -> None:
    target = layout.seed_dir(results_dir, experiment, policy, seed)
    io.ensure_dir(target)
    for name in TRAINING_FILES:
        data = committed(commit, source / name)
        io.atomic_write(target / name, lambda tmp, data=data: tmp.write_bytes(data))
    (target / layout.SUMMARY_FILE).unlink(missing_ok=True)  # it scored the policy replaced


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="+")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    parser.add_argument("--restore", action="store_true", help="write the trainings found into their rows")
    args = parser.parse_args()
    for experiment in args.experiments:
        spec = experiments.get_variant(experiment)
        for policy in spec.policies:
            if not parse_policy(policy).learned:
                continue
            for seed in parse_seeds(args.seeds):
                state, reason, _ = training_state(Step("train", experiment, policy, seed), args.results_dir)
                if state == "done":
                    print(f"{experiment} {policy} seed{seed}: up to date")
                    continue
                hit = find(args.results_dir, experiment, policy, seed)
                if hit is None:
                    print(f"{experiment} {policy} seed{seed}: {reason}; nothing in history, train it")
                    continue
                commit, source = hit
                print(f"{experiment} {policy} seed{seed}: {reason}; {source} at {commit[:10]} has it"
                      + (", restored" if args.restore else ""))
                if args.restore:
                    restore(args.results_dir, experiment, policy, seed, commit, source)


if __name__ == "__main__":
    main()
