"""Terminal miss and navigation error of the drdv-pf row against the particle count, on the
first EPISODES test episodes of an experiment (the test seed's draws for that batch size).

    python scripts/pf_particles.py exp3 --episodes 300 --particles 16 64 256 --plot docs/figures/pf-particles-exp3.png

Prints one markdown table row per particle count (docs/findings.md, "drdv-pf"); with --plot, also
writes a PNG of the miss and the navigation error against the particle count. Nothing else.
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

# Per particle count: (label, episodes.csv.gz column) of the position [m] and velocity [m/s] panels.
POSITION = (("|r_f| (terminal miss)", "r_f_norm_m"), ("nav |r| error at the end", "nav_position_error_f_m"),
            ("nav |r| error, RMS over the descent", "nav_position_error_rms_m"))
VELOCITY = (("|v_f| (touchdown speed)", "v_f_norm_mps"), ("nav |v| error at the end", "nav_velocity_error_f_mps"),
            ("nav |v| error, RMS over the descent", "nav_velocity_error_rms_mps"))


def plot(experiment: str, episodes: int, means: dict[int, dict[str, float]], path: Path) -> None:
    """Means over the episodes against the particle count, log-log: position left, velocity right."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    counts = sorted(means)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, series, unit in ((axes[0], POSITION, "m"), (axes[1], VELOCITY, "m/s")):
        for label, column in series:
            ax.plot(counts, [means[p][column] for p in counts], marker="o", label=label)
        ax.set(xscale="log", yscale="log", xlabel="particles per episode", ylabel=f"mean over episodes ({unit})")
        ax.set_xticks(counts, [str(p) for p in counts])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # only the counts run
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{experiment} drdv-pf: miss and navigation error against the particle count "
                 f"({episodes} test episodes per point)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--particles", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    parser.add_argument("--plot", type=Path, help="write the figure here (PNG)")
    args = parser.parse_args()
    spec = experiments.get_variant(args.experiment)
    for p in args.particles:
        check_particles(p, args.episodes)
    torch.set_num_threads(1)
    print("| particles | episodes | \\|r_f\\| mean / max (m) | \\|v_f\\| mean / max (m/s) | landed | "
          "nav \\|r\\| err at end, mean (m) | RMS (m) | nav \\|v\\| err at end, mean (m/s) | RMS (m/s) | CPU (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    means = {}
    for p in args.particles:
        start = time.thread_time()  # CPU time: the machine may be busy
        df, _ = evaluation.run_episodes(spec.sim, drdv_pf_controller(spec, args.results_dir, p), args.episodes,
                                        TEST_SEED)
        cpu = time.thread_time() - start
        means[p] = {column: float(df[column].mean()) for _, column in POSITION + VELOCITY}
        landed = (df["outcome"] == "landed").mean()
        print(f"| {p} | {len(df)} | {df.r_f_norm_m.mean():.1f} / {df.r_f_norm_m.max():.1f} | "
              f"{df.v_f_norm_mps.mean():.3f} / {df.v_f_norm_mps.max():.3f} | {landed:.0%} | "
              f"{df.nav_position_error_f_m.mean():.1f} | {df.nav_position_error_rms_m.mean():.1f} | "
              f"{df.nav_velocity_error_f_mps.mean():.3f} | {df.nav_velocity_error_rms_mps.mean():.3f} | {cpu:.0f} |",
              flush=True)
    if args.plot:
        plot(args.experiment, args.episodes, means, args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
