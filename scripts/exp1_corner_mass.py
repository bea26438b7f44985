"""Which exp1 test starts the GRUs miss: initial mass against downrange speed, every training
seed's misses beyond a distance over all test starts (docs/findings.md, the authors' physics).

    python scripts/exp1_corner_mass.py [ROW ...] [--beyond 5] [--out docs/figures/exp1-corner-mass.png]

ROW is EXPERIMENT/POLICY under results/ (default exp1/gru20 exp1/gru60); every seed directory of
a row counts. The shaded band is the authors' initial mass range (nominal +-5 %, REFERENCE),
inside the paper's +-10 %.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.experiments.mars import AUTHORS_MASS_FRACTION


def seed_dirs(row_dir: Path) -> list[Path]:
    """The row's seed 0 and every seed<N>/ under it that has an evaluation."""
    dirs = [row_dir] + sorted(p for p in row_dir.glob(f"{layout.SEED_PREFIX}*") if p.is_dir())
    return [d for d in dirs if (d / layout.EPISODES_FILE).exists()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", nargs="*", default=["exp1/gru20", "exp1/gru60"])
    parser.add_argument("--beyond", type=float, default=5.0, help="miss (m) beyond which an episode is drawn")
    parser.add_argument("--results-dir", type=Path, default=layout.DEFAULT_RESULTS_DIR)
    parser.add_argument("--out", type=Path, default=Path("docs/figures/exp1-corner-mass.png"))
    args = parser.parse_args()

    fig, ax = plt.subplots(figsize=(7, 4.5))
    starts = None
    for row, marker in zip(args.rows, "os^vD"):
        for d in seed_dirs(args.results_dir / row):
            episodes = pd.read_csv(d / layout.EPISODES_FILE)
            starts = episodes if starts is None else starts
            far = episodes[episodes["r_f_norm_m"] > args.beyond]
            seed = d.name if d.name.startswith(layout.SEED_PREFIX) else "seed0"
            ax.scatter(far["mass0_kg"], far["v0_x"], s=28, marker=marker, alpha=0.7,
                       label=f"{row} {seed}: {len(far)}")
    if starts is not None:
        ax.scatter(starts["mass0_kg"], starts["v0_x"], s=1, c="0.8", zorder=0, label="all test starts")
    nominal = experiments.get("exp1").sim.vehicle.nominal_wet_mass_kg
    ax.axvspan(nominal * (1 - AUTHORS_MASS_FRACTION), nominal * (1 + AUTHORS_MASS_FRACTION), color="tab:green",
               alpha=0.12, label="the authors' mass range (+-5 %)")
    ax.set_xlabel("initial mass (kg)")
    ax.set_ylabel("initial downrange velocity v0_x (m/s)")
    ax.set_title(f"exp1: test episodes missed by more than {args.beyond:g} m")
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
