"""Where exp3's far misses go: the terrain about the target with the start and end points of the
test episodes that end more than a distance out (docs/findings.md, exp3 retrained).

    python scripts/exp3_tail_map.py [ROW ...] [--beyond 300] [--out docs/figures/exp3-far-tail.png]

ROW is EXPERIMENT/POLICY under results/ (default exp3/mlp exp3/gru20 exp3/gru200). Positions are
relative to the target, as in episodes.csv.gz (r0_*: start, r_f_*: end); the map is exp3's
(its sha256 checked).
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
from gnc_meta.sim.terrain import read_terrain

HALF_WIDTH_M = 2500.0  # the part of the map shown about the target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rows", nargs="*", default=["exp3/mlp", "exp3/gru20", "exp3/gru200"])
    parser.add_argument("--beyond", type=float, default=300.0, help="miss (m) beyond which an episode is drawn")
    parser.add_argument("--results-dir", type=Path, default=layout.DEFAULT_RESULTS_DIR)
    parser.add_argument("--out", type=Path, default=Path("docs/figures/exp3-far-tail.png"))
    args = parser.parse_args()

    surface = experiments.get("exp3").sim.observation.surface  # the map and target every exp3 row flies
    terrain = read_terrain(surface.path, surface.sha256)
    x0, x1, y0, y1 = terrain.extent_m  # DTM frame: map position = r + target
    tx, ty, _ = surface.target_m
    extent = (x0 - tx, x1 - tx, y0 - ty, y1 - ty)

    fig, axes = plt.subplots(1, len(args.rows), figsize=(5.2 * len(args.rows), 5), squeeze=False)
    for ax, row in zip(axes[0], args.rows):
        episodes = pd.read_csv(args.results_dir / row / layout.EPISODES_FILE)
        far = episodes[episodes["r_f_norm_m"] > args.beyond]
        image = ax.imshow(terrain.elevation_m, origin="lower", extent=extent, cmap="gist_earth")
        ax.scatter(far["r0_x"], far["r0_y"], s=3, c="white", label=f"start ({len(far)} episodes)")
        ax.scatter(far["r_f_x"], far["r_f_y"], s=3, c="red", label=f"end, miss > {args.beyond:.0f} m")
        ax.plot(0, 0, marker="*", ms=14, c="yellow", mec="black", label="target")
        ax.set(xlim=(-HALF_WIDTH_M, HALF_WIDTH_M), ylim=(-HALF_WIDTH_M, HALF_WIDTH_M),
               xlabel="x from the target (m)", ylabel="y from the target (m)")
        ax.set_title(f"{row}: {len(far)} of {len(episodes):,} beyond {args.beyond:.0f} m", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    fig.colorbar(image, ax=axes[0].tolist(), label="elevation (m)", shrink=0.8)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
