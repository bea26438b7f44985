"""The large-scale shape of exp3 maps over the ground the descents fly over: the plane that fits
the relief best (its east-west and north-south slopes, and the share of the relief's variance it
explains), the relief's spread and its mean slope. The figures of docs/findings.md's map study.

    python scripts/map_relief.py exp3 exp3@dtm_seed=1 exp3@dtm_tilt_x=120
    python scripts/map_relief.py exp3 exp3@dtm_seed=1 --plot docs/figures/exp3-maps.png \
        --results results/ablations/exp3-map --results results/ablations/exp3-seam

With --plot, one panel a map: its relief around the descents' ground (the plane-fit window
dashed), the target, and where each of a row's 10,000 test episodes ended (the first
RESULTS/<variant>/<policy>/episodes.csv.gz found), titled with that row's mean and median miss.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

from gnc_meta import experiments
from gnc_meta.sim.terrain import read_terrain

# DTM-frame x and y span [m] of the ground under the exp3 descents (the test starts and their paths).
GROUND_X_M, GROUND_Y_M = (4000.0, 6500.0), (2000.0, 6000.0)
# The panels show a little more, so that landings short of or past the target stay in view.
VIEW_X_M, VIEW_Y_M = (3000.0, 6500.0), (2000.0, 6000.0)
TARGET_XY_M = (4000.0, 4000.0)  # the exp3 target in the DTM frame (ExperimentSpec: target (4000, 4000, 400))


def terrain_of(variant: str):
    surface = experiments.get_variant(variant).sim.observation.surface
    return read_terrain(surface.path, surface.sha256)


def window(terrain, xs: tuple[float, float], ys: tuple[float, float]) -> np.ndarray:
    """The elevations [m] of the posts within DTM-frame x in xs and y in ys (rows along +y)."""
    post, (x0, y0) = terrain.posting_m, terrain.origin_m
    cols = slice(round((xs[0] - x0) / post), round((xs[1] - x0) / post) + 1)
    rows = slice(round((ys[0] - y0) / post), round((ys[1] - y0) / post) + 1)
    return terrain.elevation_m[rows, cols].astype(np.float64)


def relief(variant: str) -> dict[str, float]:
    terrain = terrain_of(variant)
    post = terrain.posting_m
    z = window(terrain, GROUND_X_M, GROUND_Y_M)
    y, x = np.meshgrid(np.arange(z.shape[0]) * post, np.arange(z.shape[1]) * post, indexing="ij")
    design = np.stack([x.ravel(), y.ravel(), np.ones(z.size)], axis=1)
    coef, *_ = np.linalg.lstsq(design, z.ravel(), rcond=None)
    residual = z.ravel() - design @ coef
    gy, gx = np.gradient(z, post)
    return {"dz/dx m/km": 1000 * coef[0], "dz/dy m/km": 1000 * coef[1],
            "plane R2": 1.0 - residual.var() / z.var(), "spread m": z.std(),
            "mean slope": float(np.hypot(gx, gy).mean()), "ground under target m": terrain.elevation_at(4000.0, 4000.0)}


def plot(variants: list[str], results: list[Path], policy: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt

    columns = min(len(variants), 4)
    rows = -(-len(variants) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.7 * rows), squeeze=False, layout="constrained")
    for ax, variant in zip(axes.ravel(), variants):
        z = window(terrain_of(variant), VIEW_X_M, VIEW_Y_M)
        z = z[::max(1, z.shape[0] // 300), ::max(1, z.shape[1] // 300)]  # enough posts for a panel; a smaller file
        image = ax.imshow(z, origin="lower", extent=(*VIEW_X_M, *VIEW_Y_M), cmap="terrain", vmin=0, vmax=400)
        ax.add_patch(plt.Rectangle((GROUND_X_M[0], GROUND_Y_M[0]), GROUND_X_M[1] - GROUND_X_M[0],
                                   GROUND_Y_M[1] - GROUND_Y_M[0], fill=False, ls="--", lw=0.8, color="k"))
        title = textwrap.fill(variant.replace(",", ", "), 38)
        found = [d / variant / policy / "episodes.csv.gz" for d in results]
        found = [f for f in found if f.exists()]
        if found:
            episodes = pd.read_csv(found[0], usecols=["r_f_x", "r_f_y", "r_f_norm_m"])
            ax.scatter(TARGET_XY_M[0] + episodes.r_f_x, TARGET_XY_M[1] + episodes.r_f_y, s=0.3, c="k", alpha=0.25, lw=0)
            miss = episodes.r_f_norm_m
            title += f"\n{policy}: mean {miss.mean():.0f} m, median {miss.median():.0f} m"
        ax.plot(*TARGET_XY_M, marker="+", color="r", ms=12, mew=2)
        ax.set(xlim=VIEW_X_M, ylim=VIEW_Y_M, title=title)
        ax.title.set_fontsize(8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(variants):]:
        ax.set_axis_off()
    fig.colorbar(image, ax=axes, shrink=0.6, label="elevation (m)")
    fig.savefig(path, dpi=80)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("variants", nargs="+", help="exp3 variants, e.g. exp3@dtm_seed=1")
    parser.add_argument("--plot", type=Path, help="also draw the maps with the test episodes' landing points to this PNG")
    parser.add_argument("--results", type=Path, action="append", default=[],
                        help="a results directory holding VARIANT/POLICY/episodes.csv.gz (repeatable; first found wins)")
    parser.add_argument("--policy", default="gru20", help="the row whose landing points are drawn (default gru20)")
    args = parser.parse_args()
    for variant in args.variants:
        print(variant.ljust(32), "  ".join(f"{key} {value:7.2f}" for key, value in relief(variant).items()))
    if args.plot:
        plot(args.variants, args.results, args.policy, args.plot)


if __name__ == "__main__":
    main()
