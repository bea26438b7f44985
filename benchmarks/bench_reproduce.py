"""What Ray costs and gains in `gnc-meta reproduce`: one small plan (short trainings and
their evaluations) run four ways, each into a fresh results directory:

  (a) in one process, step after step (no scheduler at all: the floor);
  (b) as separate gnc-meta commands, one after another (what one would type by hand);
  (c) on local Ray with 1 worker;  (d) on local Ray with 2 workers.

Ray's overhead per task = ((c) - (a)) / number of tasks; the Ray start-up is timed apart.
Run by hand with the cores otherwise idle, not by CI:

    python benchmarks/bench_reproduce.py [--experiment exp2] [--seeds 0,1] [--episodes 150] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gnc_meta.common import io
from gnc_meta.pipeline import cluster, plan


def steps(experiment: str, seeds: list[int], episodes: int, test_episodes: int, results_dir: Path):
    planned = plan.plan([experiment], seeds, results_dir, episodes, test_episodes)
    return [p for p in planned if p.step.kind in ("train", "evaluate") and p.step.policy != "drdv"]


def in_process(args, root: Path) -> float:
    start = time.perf_counter()
    for p in steps(args.experiment, args.seeds, args.episodes, args.test_episodes, root):
        cluster.execute_step(p.step, root)
    return time.perf_counter() - start


def as_commands(args, root: Path) -> float:
    start = time.perf_counter()
    for p in steps(args.experiment, args.seeds, args.episodes, args.test_episodes, root):
        s = p.step
        if s.kind == "train":
            flags = ["--policy", "mlp"] if s.policy == "mlp" else ["--steps", s.policy.removeprefix("gru")]
            command = ["train", s.experiment, *flags, "--episodes", str(s.episodes), "--seed", str(s.seed)]
        else:
            command = ["evaluate", s.experiment, "-p", s.policy, "--episodes", str(s.episodes)]
        subprocess.run([sys.executable, "-m", "gnc_meta", *command, "--results-dir", str(root)],
                       check=True, capture_output=True)
    return time.perf_counter() - start


def on_ray(args, root: Path, workers: int) -> tuple[float, float]:
    planned = steps(args.experiment, args.seeds, args.episodes, args.test_episodes, root)
    start = time.perf_counter()
    ray = cluster.start(None, workers)
    started = time.perf_counter()
    outcome = cluster.run(planned, root, ray)
    assert all(v == "done" for v in outcome.values()), outcome
    return started - start, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", default="exp2")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--episodes", type=int, default=150, help="training episodes per training (5 updates)")
    parser.add_argument("--test-episodes", type=int, default=1000)
    parser.add_argument("--json", type=Path, default=None, metavar="PATH")
    args = parser.parse_args()
    code = io.code_version()  # the code that runs, before a commit can move HEAD
    args.seeds = plan.parse_seeds(args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        n = len(steps(args.experiment, args.seeds, args.episodes, args.test_episodes, Path(tmp) / "count"))
        figures = {"in_process_s": in_process(args, Path(tmp) / "a"),
                   "commands_s": as_commands(args, Path(tmp) / "b")}
        figures["ray_start_1_s"], figures["ray_1_worker_s"] = on_ray(args, Path(tmp) / "c", 1)
        figures["ray_start_2_s"], figures["ray_2_workers_s"] = on_ray(args, Path(tmp) / "d", 2)
    figures = {k: round(v, 2) for k, v in figures.items()}
    overhead = (figures["ray_1_worker_s"] - figures["in_process_s"]) / n
    print(f"plan: {args.experiment}, seeds {args.seeds}, {n} tasks (trainings of {args.episodes} episodes "
          f"and {args.test_episodes}-episode evaluations); load average {os.getloadavg()[0]:.2f}")
    print(f"  (a) one process, in turn       {figures['in_process_s']:7.1f} s")
    print(f"  (b) gnc-meta commands, in turn {figures['commands_s']:7.1f} s")
    print(f"  (c) Ray, 1 worker              {figures['ray_1_worker_s']:7.1f} s  (+ {figures['ray_start_1_s']:.1f} s start)")
    print(f"  (d) Ray, 2 workers             {figures['ray_2_workers_s']:7.1f} s  (+ {figures['ray_start_2_s']:.1f} s start)")
    print(f"  Ray's overhead per task against (a): {overhead:+.2f} s; 2 workers against 1: "
          f"{figures['ray_1_worker_s'] / figures['ray_2_workers_s']:.2f}x")
    if args.json:
        io.write_json(args.json, {"benchmark": "reproduce", "experiment": args.experiment, "seeds": args.seeds,
                                  "tasks": n, "episodes": args.episodes, "test_episodes": args.test_episodes,
                                  "loadavg_1_5_15": list(os.getloadavg()), "code": code,
                                  "overhead_per_task_s": round(overhead, 3), **figures})


if __name__ == "__main__":
    main()
