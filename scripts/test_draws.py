"""How much of a table cell is the draw of the test episodes: the committed rows (training seed 0,
as trained) flown on other sets of 10,000 test episodes (test seeds 1, 2, ...), beside the
committed test (seed 0) and the paper's value.

    python scripts/test_draws.py exp3-pointing mlp gru20 gru60 --test-seeds 1-4

The paper's tables are one draw of 10,000 test episodes; so is ours. A mean moves little from one
draw to the next, but a max is set by the few hardest starts a draw happens to hold, so a max
cell above the paper's may be the draw as much as the policy. Each evaluation's summary.json and
manifest.json are kept under results/ablations/test-draws/<experiment>/test-seed<K>/<policy>/
(the per-episode files are not: 1 MB each); the cells of every draw go to
results/ablations/test-draws/<experiment>/cells.csv, and a Markdown table to cells.md beside it
and to the terminal: per cell,
the committed value, the min / median / max over all the draws, the paper's value and how many
draws are at or below it (tables.at_or_below_paper: at the paper's printed precision, as
../shared/tools/paper_gap.py),
then paper_gap.py's count for each draw.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd
import torch

from gnc_meta import experiments
from gnc_meta.common import io, layout
from gnc_meta.common.errors import UserError
from gnc_meta.controllers import load_controller
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.pipeline import stages
from gnc_meta.reporting import tables

KEPT = (layout.SUMMARY_FILE, "manifest.json")
CELLS = (("position", "position_m", "mean"), ("position", "position_m", "max"),
         ("velocity", "velocity_mps", "mean"), ("velocity", "velocity_mps", "max"))


def parse_range(text: str) -> list[int]:
    """'1-4' or '1,3,5' -> test seeds (each at least 1: seed 0 is the committed test)."""
    try:
        if "-" in text:
            lo, hi = (int(p) for p in text.split("-"))
            seeds = list(range(lo, hi + 1))
        else:
            seeds = sorted({int(p) for p in text.split(",")})
    except ValueError:
        raise UserError(f"--test-seeds takes a range (1-4) or a list (1,2,3), got {text!r}") from None
    if not seeds or min(seeds) < 1:
        raise UserError(f"--test-seeds are 1 or more (0 is the committed test), got {text!r}")
    return seeds


def kept_for(keep: Path, policy_sha: str) -> bool:
    """Whether `keep` holds a draw made with the policy of this sha256 (a retrained row's old
    draws are redone)."""
    if not (keep / layout.SUMMARY_FILE).exists() or not (keep / "manifest.json").exists():
        return False
    manifest = json.loads((keep / "manifest.json").read_text())
    return manifest.get("policy_file", {}).get("sha256") == policy_sha


def draw(spec, policies, test_seeds, results_dir: Path, out_dir: Path, episodes: int) -> list[dict]:
    """Evaluate each policy on each test seed; the kept files go to out_dir; return the cells."""
    unit_scale = tables.VELOCITY_SCALE[spec.velocity_unit]
    rows = []
    for name in policies:
        pid = parse_policy(name)
        if not pid.learned:
            raise UserError(f"{name} is not a trained policy; test_draws flies mlp or gru<T> rows")
        source = layout.seed_dir(results_dir, spec.name, pid.name, 0)
        summaries = {0: tables.load_summary(source)}
        controller = load_controller(spec, pid, results_dir, 0)
        policy_sha = io.sha256((source / layout.POLICY_FILE).read_bytes())
        for test_seed in test_seeds:
            keep = out_dir / spec.name / f"test-seed{test_seed}" / pid.name
            if kept_for(keep, policy_sha):  # resumable: a draw done with this very policy is not redone
                summaries[test_seed] = json.loads((keep / layout.SUMMARY_FILE).read_text())
                continue
            with tempfile.TemporaryDirectory() as scratch:
                src = layout.seed_dir(Path(scratch), spec.name, pid.name, 0)
                src.mkdir(parents=True)
                for file in (layout.POLICY_FILE, layout.TRAIN_MANIFEST_FILE):  # the manifest records the policy's sha256
                    shutil.copy2(source / file, src / file)
                ev = stages.evaluate_row(spec, pid, episodes, test_seed, Path(scratch), controller=controller,
                                         extra={"policy_source": str(source)})
                keep.mkdir(parents=True, exist_ok=True)
                for file in KEPT:
                    shutil.copy2(src / file, keep / file)
            summaries[test_seed] = ev.summary
            p = ev.summary["position_m"]
            print(f"{spec.name} {pid.name} test seed {test_seed}: |r_f| {p['mean']:.2f} / {p['sigma']:.2f} / "
                  f"{p['max']:.2f} m", flush=True)
        for test_seed, s in summaries.items():
            for quantity, key, stat in CELLS:
                scale = unit_scale if quantity == "velocity" else 1.0
                rows.append({"policy": pid.name, "test_seed": test_seed, "quantity": quantity, "stat": stat,
                             "value": s[key][stat] * scale})
    return rows


def paper_value(spec, policy: str, quantity: str, stat: str) -> float | None:
    """The paper's value of a cell, in the table's units (None where it prints none)."""
    if spec.paper is None:
        return None
    ref = (spec.paper.position_m if quantity == "position" else spec.paper.velocity).get(policy)
    return getattr(ref, stat) if ref else None


def markdown(spec, cells: pd.DataFrame) -> str:
    cells = cells.assign(paper=[paper_value(spec, r.policy, r.quantity, r.stat) for r in cells.itertuples()])
    cells["hit"] = [p is not None and tables.at_or_below_paper(v, p) for v, p in zip(cells.value, cells.paper)]
    lines = [f"| {spec.name} cell | committed (test seed 0) | min / median / max over {cells.test_seed.nunique()} draws "
             f"| paper | draws at or below the paper |", "|---|---|---|---|---|"]
    for (policy, quantity, stat), group in cells.groupby(["policy", "quantity", "stat"], sort=False):
        values, paper = group.set_index("test_seed")["value"], group.paper.iloc[0]
        hits = f"{group.hit.sum()} of {len(group)}" if paper is not None else "--"
        lines.append(f"| {policy} {quantity} {stat} | {tables.fmt(values[0], 2)} | {tables.fmt(values.min(), 2)} / "
                     f"{tables.fmt(values.median(), 2)} / {tables.fmt(values.max(), 2)} | "
                     f"{'--' if paper is None else f'{paper:g}'} | {hits} |")
    compared = cells[cells.paper.notna()]
    per_draw = [f"test seed {seed}: {group.hit.sum()} of {len(group)}" for seed, group in compared.groupby("test_seed")]
    lines.append("")
    lines.append("Cells at or below the paper's, per draw (paper_gap.py's count): " + "; ".join(per_draw))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment")
    parser.add_argument("policies", nargs="+", help="mlp or gru<T> (training seed 0, as committed)")
    parser.add_argument("--test-seeds", default="1-4", help="other test draws, e.g. 1-4 (default)")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    parser.add_argument("--out-dir", type=Path, default=Path("results") / "ablations" / "test-draws")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as the committed evaluations
    try:
        spec = experiments.get(args.experiment)
        if args.episodes < 1:
            raise UserError(f"--episodes must be at least 1, got {args.episodes}")
        stages.check_before_work(spec, args.episodes)
        rows = draw(spec, args.policies, parse_range(args.test_seeds), args.results_dir, args.out_dir, args.episodes)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    cells = pd.DataFrame(rows)
    (args.out_dir / spec.name).mkdir(parents=True, exist_ok=True)
    cells.to_csv(args.out_dir / spec.name / "cells.csv", index=False)
    table = markdown(spec, cells)
    (args.out_dir / spec.name / "cells.md").write_text(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
