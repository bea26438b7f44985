"""Print the README's Status tables from the committed results (Markdown), one per experiment.

    python scripts/status_rows.py [EXPERIMENT ...] [--results-dir results]

Each row: ours | paper for |r_f| and |v_f| (mean / sigma / max) and the share of test
episodes within the landing limits. A learned row is marked † when it was trained before
the training-fidelity fix of issue 9 (docs/fidelity.md): a Mars row whose training
manifest records no path glideslope, or any row whose log-variance learning-rate scale
is not the authors' 6.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gnc_meta import experiments, layout, tables
from gnc_meta.guidance.catalog import parse_policy

DEFAULT = ("exp1", "exp5", "exp2", "exp4", "mars-gravity")


def stale(results_dir: Path, spec, name: str) -> bool:
    path = layout.row_dir(results_dir, spec.name, name) / layout.TRAIN_MANIFEST_FILE
    if not parse_policy(name).learned or not path.exists():
        return False
    manifest = json.loads(path.read_text())
    old_bonus = spec.sim.asteroid is None and manifest["sim"]["reward"].get("glideslope") != "path"
    return old_bonus or manifest["train"].get("log_var_lr_scale") != 6.0


def triple(values, decimals: int) -> str:
    return " / ".join(tables.fmt(v, decimals) for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiments", nargs="*", default=DEFAULT)
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    args = parser.parse_args()
    for name in args.experiments:
        spec = experiments.get_variant(name)
        position, velocity = tables.build(spec, args.results_dir)[:2]  # the deterministic test
        print(f"{spec.name}:\n")
        print(f"| policy | \\|r_f\\| (m) | paper | \\|v_f\\| ({velocity.unit}) | paper | within limits |")
        print("|---|---|---|---|---|---|")
        for policy, row in position.frame.iterrows():
            if row["episodes"] is None or row["episodes"] != row["episodes"]:
                continue  # a paper row we have not evaluated
            vel = velocity.frame.loc[policy]
            cells = [row["label"] + (" †" if stale(args.results_dir, spec, policy) else ""),
                     triple([row[f"ours_{s}"] for s in tables.STATS], position.decimals),
                     triple([row[f"paper_{s}"] for s in tables.STATS], position.decimals),
                     triple([vel[f"ours_{s}"] for s in tables.STATS], velocity.decimals),
                     triple([vel[f"paper_{s}"] for s in tables.STATS], velocity.decimals),
                     tables.fmt_percent(row["within_limits"])]
            print("| " + " | ".join(cells) + " |")
        print()


if __name__ == "__main__":
    main()
