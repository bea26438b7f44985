"""Terminal miss and navigation error of the drdv-pf row against the particle count, on the
first EPISODES test episodes of an experiment (the test seed's draws for that batch size).

    python scripts/pf_particles.py exp3 --episodes 200 --particles 16 64 256

Prints one markdown table row per particle count (docs/findings.md, "drdv-pf"); writes nothing.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from gnc_meta import evaluation, experiments
from gnc_meta.controllers import drdv_pf_controller
from gnc_meta.guidance.filter_config import check_particles
from gnc_meta.pipeline.plan import TEST_SEED


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--particles", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    args = parser.parse_args()
    spec = experiments.get_variant(args.experiment)
    for p in args.particles:
        check_particles(p, args.episodes)
    torch.set_num_threads(1)
    print("| particles | episodes | \\|r_f\\| mean / max (m) | \\|v_f\\| mean / max (m/s) | landed | "
          "nav \\|r\\| err at end, mean (m) | RMS (m) | nav \\|v\\| err at end, mean (m/s) | RMS (m/s) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for p in args.particles:
        start = time.perf_counter()
        df, _ = evaluation.run_episodes(spec.sim, drdv_pf_controller(spec, args.results_dir, p), args.episodes,
                                        TEST_SEED)
        wall = time.perf_counter() - start
        landed = (df["outcome"] == "landed").mean()
        print(f"| {p} | {len(df)} | {df.r_f_norm_m.mean():.1f} / {df.r_f_norm_m.max():.1f} | "
              f"{df.v_f_norm_mps.mean():.3f} / {df.v_f_norm_mps.max():.3f} | {landed:.0%} | "
              f"{df.nav_position_error_f_m.mean():.1f} | {df.nav_position_error_rms_m.mean():.1f} | "
              f"{df.nav_velocity_error_f_mps.mean():.3f} | {df.nav_velocity_error_rms_mps.mean():.3f} | {wall:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
