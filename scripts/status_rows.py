"""The README's Status tables from the committed results (Markdown), one per experiment.

    python scripts/status_rows.py [EXPERIMENT ...] [--results-dir results] [--write README.md]

Each row: ours (seed 0, the table's row) | paper for |r_f| and |v_f| (mean / sigma / max), the
share of test episodes within the landing limits, the share that touched down at all (the rest
ended on a constraint, at the time limit or diverged), and over every evaluated training seed how
the paper's four cells (mean and max of |r_f| and |v_f|) stand: reached by all seeds / some /
none ("systematic"). A learned row is marked † when `gnc-meta reproduce` would retrain it
(its training is not the one the code would run now, e.g. another GRU init). With --write,
the tables replace what lies between the file's <!-- status:begin --> and <!-- status:end -->.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gnc_meta import experiments
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.pipeline import plan
from gnc_meta.reporting import tables

DEFAULT = ("exp1", "exp2", "exp4", "exp5", "mars", "mars-gravity", "exp3", "exp3-pointing", "exp6")
BEGIN, END = "<!-- status:begin -->", "<!-- status:end -->"


def stale(results_dir: Path, spec, policy: str) -> bool:
    if not parse_policy(policy).learned:
        return False
    state, _, _ = plan.training_state(plan.Step("train", spec.name, policy, 0), results_dir)
    return state != "done"


def triple(values, decimals: int) -> str:
    return " / ".join(tables.fmt(v, decimals) for v in values)


def markdown(names, results_dir: Path) -> str:
    out = []
    for name in names:
        spec = experiments.get_variant(name)
        position, velocity = tables.build(spec, results_dir)[:2]  # the deterministic test
        spread = tables.seed_spread(spec, results_dir)
        out += [f"**{spec.name}** ({spec.reproduces or 'beyond the paper'}):", "",
                f"| policy | \\|r_f\\| (m) | paper | \\|v_f\\| ({velocity.unit}) | paper | within limits "
                "| landed | seeds | cells all / some / none |", "|---|---|---|---|---|---|---|---|---|"]
        for policy, row in position.frame.iterrows():
            if row["episodes"] is None or row["episodes"] != row["episodes"]:
                continue  # a paper row we have not evaluated
            vel = velocity.frame.loc[policy]
            cells = spread.loc[[policy]] if not spread.empty and policy in spread.index else None
            with_paper = None if cells is None else cells[cells["reached"] != "--"]
            reach = ("--" if with_paper is None or with_paper.empty else
                     " / ".join(str(int((with_paper["reached"] == r).sum())) for r in tables.REACHED))
            seeds = "--" if cells is None else str(len(cells["seeds"].iloc[0].split(",")))
            out.append("| " + " | ".join([
                row["label"] + (" †" if stale(results_dir, spec, policy) else ""),
                triple([row[f"ours_{s}"] for s in tables.STATS], position.decimals),
                triple([row[f"paper_{s}"] for s in tables.STATS], position.decimals),
                triple([vel[f"ours_{s}"] for s in tables.STATS], velocity.decimals),
                triple([vel[f"paper_{s}"] for s in tables.STATS], velocity.decimals),
                tables.fmt_percent(row["within_limits"]), tables.fmt_percent(row["landed"]), seeds, reach]) + " |")
        out.append("")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiments", nargs="*", default=DEFAULT)
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    parser.add_argument("--write", type=Path, help="replace the status block of this file (README.md)")
    args = parser.parse_args()
    text = markdown(args.experiments, args.results_dir)
    if args.write is None:
        print(text)
        return
    page = args.write.read_text()
    if BEGIN not in page or END not in page:
        parser.error(f"{args.write} has no {BEGIN} ... {END} block")
    head, rest = page.split(BEGIN, 1)
    args.write.write_text(head + BEGIN + "\n" + text + rest[rest.index(END):])


if __name__ == "__main__":
    main()
