"""Ray casts per second on the Bennu shape models: Embree (embreex), the exact pure-torch
caster (the path without embreex) and trimesh's default intersector (needs rtree), in one
process on the same rays, with the agreement of each against Embree.

    python benchmarks/bench_raycast.py [--rays 50000] [--shape spc|radar]

The rays are exp6's: five LIDAR beams from 10,000 landers 900 to 1100 m from the target,
aimed about the asteroid. Run by hand, not by CI.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gnc_meta.experiments.exp6 import BENNU_RADAR, BENNU_SPC
from gnc_meta.sim.mesh import MeshCaster, load_shape, placed_vertices

SLOW_RAYS = {"torch": 2_000, "trimesh": 200}  # fewer rays for the slow casters (rays/s is what counts)


def lidar_rays(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    polar, azimuth = np.radians(rng.uniform(0, 22.5, n)), np.radians(rng.uniform(-180, 180, n))
    distance = rng.uniform(900, 1100, n)
    origins = distance[:, None] * np.column_stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth),
                                                   np.cos(polar)])
    aim = rng.normal(scale=150.0, size=(n, 3)) - np.array([0.0, 0.0, 250.0]) - origins
    return origins, aim / np.linalg.norm(aim, axis=1, keepdims=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rays", type=int, default=50_000, help="rays for Embree (one exp6 step of 10,000 landers)")
    parser.add_argument("--shape", choices=("spc", "radar"), default="spc")
    args = parser.parse_args()
    surface = BENNU_SPC if args.shape == "spc" else BENNU_RADAR
    mesh, _ = load_shape(surface.resolved_path(), surface.units, surface.mean_radius_m)
    vertices = placed_vertices(mesh)
    origins, directions = lidar_rays(args.rays)
    print(f"{surface.path}: {len(mesh.faces):,} facets")
    reference = None
    for backend in ("embree", "torch", "trimesh"):
        n = SLOW_RAYS.get(backend, args.rays)
        try:
            caster = MeshCaster(vertices, mesh.faces, backend=backend)
            caster.cast(origins[:10], directions[:10])  # builds trimesh's tree outside the timing
        except ImportError as exc:
            print(f"{backend:8s} skipped: {exc} (pip install -e '.[bench]')")
            continue
        start = time.perf_counter()
        ranges, hit = caster.cast(origins[:n], directions[:n])
        wall = time.perf_counter() - start
        if reference is None:
            reference = ranges
        both = hit & np.isfinite(reference[:n])
        agree = np.abs(ranges[both] - reference[:n][both]).max() if both.any() else float("nan")
        same_hits = (hit == np.isfinite(reference[:n])).mean()
        print(f"{backend:8s} {n / wall:12,.0f} rays/s  ({n:,} rays in {wall:.3f} s; hit {hit.mean():.1%}, "
              f"same hits as embree {same_hits:.2%}, max |range - embree| {agree:.2e} m)")


if __name__ == "__main__":
    main()
