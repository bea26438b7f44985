"""One Markdown table for a study: every trained row under a results folder, side by side.

    python scripts/study_table.py results/ablations/exp6-items [--baseline exp6]
    python scripts/study_table.py results/ablations/exp3-seam results/ablations/exp3-map --baseline exp3

A study is a folder of rows trained at one budget (e.g. exp6 and exp6@KEY=VALUE, one item of the
authors' exp6 at a time), laid out as results/ (EXPERIMENT/POLICY/); several folders make one table
(a study that reuses another's rows). Each row: the test miss and
touchdown speed (mean / sigma / max) with the mean action and, where evaluated, with the trained
exploration noise (test-noise/), the share landed, the training batches' mean miss over the last
100 updates, and the critic's explained variance over the second half of training. With
--baseline, the change of each deterministic mean miss against that experiment's row.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.common.errors import UserError
from gnc_meta.reporting import tables


def summary(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def triple(stats: dict, scale: float) -> str:
    return " / ".join(tables.fmt(stats[k] * scale, 1) for k in tables.STATS)


def row_cells(row_dir: Path, speed_scale: float, speed_unit: str) -> tuple[dict, float | None]:
    det, noisy = summary(row_dir / layout.SUMMARY_FILE), summary(row_dir / layout.TEST_NOISE_DIR / layout.SUMMARY_FILE)
    curve = pd.read_csv(row_dir / layout.CURVE_FILE)
    cells = {"episodes trained": f"{int(curve['episodes'].iloc[-1]):,}"}
    for mode, s in (("mean action", det), ("with noise", noisy)):
        cells[f"\\|r_f\\| m, {mode}"] = triple(s["position_m"], 1.0) if s else "--"
        cells[f"\\|v_f\\| {speed_unit}, {mode}"] = triple(s["velocity_mps"], speed_scale) if s else "--"
    cells["landed"] = f"{det['outcomes']['landed'] / det['episodes']:.1%}" if det else "--"
    cells["batches, last 100 updates (m)"] = f"{curve['r_mean'].tail(100).mean():.1f}"
    cells["critic EV, second half"] = f"{curve['explained_variance'].iloc[len(curve) // 2:].mean():.2f}"
    return cells, (det["position_m"]["mean"] if det else None)


def fail(message: str) -> None:
    print(message, file=sys.stderr)
    sys.exit(2)


def markdown(frame: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(frame.columns) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=Path, nargs="+", help="one or more study folders")
    parser.add_argument("--baseline", help="experiment whose rows the others are compared with")
    args = parser.parse_args()
    folders = []  # (study folder, its experiments)
    for study in args.study:
        if not study.is_dir():
            fail(f"{study} is not a folder; give a study's results folder")
        try:
            folders.append((study, [experiments.get_variant(p.name) for p in sorted(study.iterdir()) if p.is_dir()]))
        except UserError as error:  # e.g. a folder laid out POLICY/ rather than EXPERIMENT/POLICY/
            fail(f"{study} is not laid out as EXPERIMENT/POLICY/: {error}")
    specs = [spec for _, found in folders for spec in found]
    # one speed unit for the study: the paper's for the first experiment that has a paper table
    unit = next((s.paper.velocity_unit for s in specs if s.paper), "m/s")
    scale = tables.VELOCITY_SCALE[unit]
    rows, means = [], {}
    for study, found in folders:
        for spec in found:
            exp_dir = study / spec.name
            for row_dir in sorted(p for p in exp_dir.iterdir() if (p / layout.CURVE_FILE).exists()):
                cells, mean = row_cells(row_dir, scale, unit)
                means[(spec.name, row_dir.name)] = mean
                rows.append({"experiment": spec.name, "policy": row_dir.name, **cells})
    if not rows:
        fail(f"no trained rows under {', '.join(map(str, args.study))}; train some first")
    frame = pd.DataFrame(rows)
    if args.baseline:
        def change(r):
            base, mine = means.get((args.baseline, r["policy"])), means.get((r["experiment"], r["policy"]))
            return "--" if base is None or mine is None else f"{mine - base:+.1f}"
        frame["change of the mean miss (m)"] = frame.apply(change, axis=1)
    print(markdown(frame))


if __name__ == "__main__":
    main()
