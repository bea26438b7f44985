"""The large-scale shape of exp3 maps over the ground the descents fly over: the plane that fits
the relief best (its east-west and north-south slopes, and the share of the relief's variance it
explains), the relief's spread and its mean slope. The figures of docs/findings.md's map study.

    python scripts/map_relief.py exp3 exp3@dtm_seed=1 exp3@dtm_tilt_x=120
"""

from __future__ import annotations

import argparse

import numpy as np

from gnc_meta import experiments
from gnc_meta.sim.terrain import read_terrain

# DTM-frame x and y span [m] of the ground under the exp3 descents (the test starts and their paths).
GROUND_X_M, GROUND_Y_M = (4000.0, 6500.0), (2000.0, 6000.0)


def relief(variant: str) -> dict[str, float]:
    surface = experiments.get_variant(variant).sim.observation.surface
    terrain = read_terrain(surface.path, surface.sha256)
    post, (x0, y0) = terrain.posting_m, terrain.origin_m
    cols = slice(round((GROUND_X_M[0] - x0) / post), round((GROUND_X_M[1] - x0) / post) + 1)
    rows = slice(round((GROUND_Y_M[0] - y0) / post), round((GROUND_Y_M[1] - y0) / post) + 1)
    z = terrain.elevation_m[rows, cols].astype(np.float64)
    y, x = np.meshgrid(np.arange(z.shape[0]) * post, np.arange(z.shape[1]) * post, indexing="ij")
    design = np.stack([x.ravel(), y.ravel(), np.ones(z.size)], axis=1)
    coef, *_ = np.linalg.lstsq(design, z.ravel(), rcond=None)
    residual = z.ravel() - design @ coef
    gy, gx = np.gradient(z, post)
    return {"dz/dx m/km": 1000 * coef[0], "dz/dy m/km": 1000 * coef[1],
            "plane R2": 1.0 - residual.var() / z.var(), "spread m": z.std(),
            "mean slope": float(np.hypot(gx, gy).mean()), "ground under target m": terrain.elevation_at(4000.0, 4000.0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("variants", nargs="+", help="exp3 variants, e.g. exp3@dtm_seed=1")
    for variant in parser.parse_args().variants:
        print(variant.ljust(32), "  ".join(f"{key} {value:7.2f}" for key, value in relief(variant).items()))


if __name__ == "__main__":
    main()
