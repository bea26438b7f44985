"""Rays/s of experiment 3's two range models over the default DTM (run by hand).

    python benchmarks/bench_altimeter.py [--experiment exp3] [--episodes 10000] [--threads 1]

Casts the four radar beams of `--episodes` landers drawn from the experiment's initial
conditions (the widest footprints of an episode, from 2300 to 2400 m) with
(a) the paper's fast plane-stack model (381 planes, 1 m apart) and (b) the exact ray cast
of the bilinear surface (cell by cell, analytic); prints rays/s of each and the fast
model's error against the exact one on those beams (mean / std / max |error|, share > 10 m).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import torch

from gnc_meta import experiments
from gnc_meta.sim.heightfield import HeightFieldSurface
from gnc_meta.sim.lander import LanderSim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="exp3")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    spec = experiments.get(args.experiment).sim
    sensor = spec.observation
    sim = LanderSim(spec, args.episodes, torch.Generator().manual_seed(0))
    r, v = sim.rows.state.r, sim.rows.state.v
    directions = sensor.beams.directions(sensor.pointing.boresight(r, v))  # (N, 4, 3)
    rays = directions.shape[0] * directions.shape[1]
    results = {}
    for model in ("fast", "exact"):
        surface = HeightFieldSurface(replace(sensor.surface, model=model))
        surface.ray_cast(r[:10], directions[:10])  # warm-up
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            ranges, hit = surface.ray_cast(r, directions)
            best = min(best, time.perf_counter() - t0)
        results[model] = (ranges, hit)
        print(f"{model:5s}: {rays:,} rays in {best:.3f} s = {rays / best:,.0f} rays/s "
              f"({surface.planes} planes)" if model == "fast" else
              f"{model:5s}: {rays:,} rays in {best:.3f} s = {rays / best:,.0f} rays/s")
    (rf, hf), (rx, hx) = results["fast"], results["exact"]
    both = hf & hx
    error = (rf - rx)[both]
    print(f"fast - exact over {int(both.sum()):,} beams: mean {float(error.mean()):.2f} m, "
          f"std {float(error.std()):.2f} m, max |error| {float(error.abs().max()):.1f} m, "
          f"|error| > 10 m: {100 * float((error.abs() > 10).double().mean()):.2f} %")


if __name__ == "__main__":
    main()
