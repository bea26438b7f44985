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
draws are at or below it (at the paper's printed precision, as ../shared/tools/paper_gap.py),
then paper_gap.py's count for each draw.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd
import torch

from gnc_meta import experiments
from gnc_meta.common import layout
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


def at_paper_precision(ours: float, paper_text: str) -> bool:
    digits = len(paper_text.split(".")[1]) if "." in paper_text else 0
    return round(ours, max(digits, 1)) <= float(paper_text)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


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
        committed = tables.load_summary(layout.seed_dir(results_dir, spec.name, pid.name, 0))
        summaries = {0: committed}
        controller = load_controller(spec, pid, results_dir, 0)
        policy_sha = sha256(layout.seed_dir(results_dir, spec.name, pid.name, 0) / layout.POLICY_FILE)
        for test_seed in test_seeds:
            keep = out_dir / spec.name / f"test-seed{test_seed}" / pid.name
            if kept_for(keep, policy_sha):  # resumable: a draw done with this very policy is not redone
                summaries[test_seed] = json.loads((keep / layout.SUMMARY_FILE).read_text())
                continue
            with tempfile.TemporaryDirectory() as scratch:
                source = layout.seed_dir(results_dir, spec.name, pid.name, 0)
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


def paper_texts(spec, results_dir: Path) -> dict:
    """(policy, quantity, stat) -> the paper's value as printed in the committed table.csv (a
    string: its precision decides the comparison)."""
    table_csv = results_dir / spec.name / "table.csv"
    if not table_csv.exists():
        return {}
    frame = pd.read_csv(table_csv, dtype=str)
    if "test" in frame:
        frame = frame[frame["test"] == "deterministic"]
    out = {}
    for r in frame.itertuples(index=False):
        for stat in ("mean", "max"):
            text = getattr(r, f"paper_{stat}")
            if isinstance(text, str) and text not in ("", "nan"):
                out[(r.policy, r.quantity, stat)] = text
    return out


def markdown(spec, cells: pd.DataFrame, results_dir: Path) -> str:
    paper = paper_texts(spec, results_dir)
    lines = [f"| {spec.name} cell | committed (test seed 0) | min / median / max over {cells.test_seed.nunique()} draws "
             f"| paper | draws at or below the paper |", "|---|---|---|---|---|"]
    for (policy, quantity, stat), group in cells.groupby(["policy", "quantity", "stat"], sort=False):
        values = group.set_index("test_seed")["value"]
        text = paper.get((policy, quantity, stat))
        hits = f"{sum(at_paper_precision(v, text) for v in values)} of {len(values)}" if text else "--"
        lines.append(f"| {policy} {quantity} {stat} | {tables.fmt(values[0], 2)} | {tables.fmt(values.min(), 2)} / "
                     f"{tables.fmt(values.median(), 2)} / {tables.fmt(values.max(), 2)} | {text or '--'} | {hits} |")
    per_draw = []
    for test_seed, group in cells.groupby("test_seed"):
        texts = [(r.value, paper.get((r.policy, r.quantity, r.stat))) for r in group.itertuples()]
        texts = [(v, t) for v, t in texts if t]
        per_draw.append(f"test seed {test_seed}: {sum(at_paper_precision(v, t) for v, t in texts)} of {len(texts)}")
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
    table = markdown(spec, cells, args.results_dir)
    (args.out_dir / spec.name / "cells.md").write_text(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
