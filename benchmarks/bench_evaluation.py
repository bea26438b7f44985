"""Batched evaluation vs one episode at a time through the gym env (run by hand).

    python benchmarks/bench_evaluation.py [--experiment exp1] [--policy drdv] [--episodes 10000]
        [--single-episodes 50] [--threads N] [--seed 0] [--results-dir results]

(a) `gnc_meta.evaluation.run_episodes`: all episodes as one batched LanderSim,
    driven by the batched controller (DR/DV, or a trained policy from --results-dir);
(b) the same simulator and controller one episode at a time through
    `gnc_meta.envs.LanderEnv` (a LanderSim with one row per reset).

Prints episodes/s and env-steps/s of both, the speed-up of (a) over (b), the
mean terminal |r_f| / |v_f| of each (a sanity check that both ran the same
problem) and the peak RSS of the process.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np
import torch

from gnc_meta import experiments
from gnc_meta.common import io
from gnc_meta.common.errors import UserError
from gnc_meta.controllers import load_controller
from gnc_meta.envs import LanderEnv
from gnc_meta.evaluation import run_episodes
from gnc_meta.guidance.catalog import parse_policy


def bench_batched(exp, controller, episodes: int, seed: int) -> dict:
    t0 = time.perf_counter()
    df, steps = run_episodes(exp.sim, controller, episodes, seed)
    wall = time.perf_counter() - t0
    return {"episodes": episodes, "steps": steps, "wall_s": wall,
            "r_f": float(df["r_f_norm_m"].mean()), "v_f": float(df["v_f_norm_mps"].mean())}


def bench_single(exp, controller, episodes: int, seed: int) -> dict:
    env = LanderEnv(exp.sim)
    steps, r_f, v_f = 0, [], []
    t0 = time.perf_counter()
    with torch.no_grad():
        for i in range(episodes):
            env.reset(seed=seed if i == 0 else None)
            state = controller.initial_state(1)  # a recurrent policy's memory starts empty
            while True:
                action, state = controller.act(env.sim.observe(), state)
                _, _, terminated, truncated, info = env.step(action[0].numpy())
                steps += 1
                if terminated or truncated:
                    r_f.append(info["r_f_norm_m"])
                    v_f.append(info["v_f_norm_mps"])
                    break
    wall = time.perf_counter() - t0
    return {"episodes": episodes, "steps": steps, "wall_s": wall,
            "r_f": float(np.mean(r_f)), "v_f": float(np.mean(v_f))}


def print_table(title: str, rows: list[tuple[str, dict]], speedup: dict) -> None:
    header = ["mode", "episodes", "env steps", "wall [s]", "episodes/s", "env-steps/s",
              "mean |r_f| [m]", "mean |v_f| [m/s]"]
    body = [[name, f"{r['episodes']:,}", f"{r['steps']:,}", f"{r['wall_s']:.2f}",
             f"{r['episodes'] / r['wall_s']:,.1f}", f"{r['steps'] / r['wall_s']:,.0f}",
             f"{r['r_f']:.3f}", f"{r['v_f']:.3f}"] for name, r in rows]
    body.append(["speed-up (a)/(b)", "", "", "", f"{speedup['episodes']:,.1f}x",
                 f"{speedup['steps']:,.1f}x", "", ""])
    try:
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table
    except ImportError:
        widths = [max(len(h), *(len(row[i]) for row in body)) for i, h in enumerate(header)]
        print(title)
        print("  ".join(h.rjust(w) for h, w in zip(header, widths)))
        for row in body:
            print("  ".join(c.rjust(w) for c, w in zip(row, widths)))
        return
    table = Table(title=title)
    for i, h in enumerate(header):
        table.add_column(escape(h), justify="left" if i == 0 else "right", no_wrap=True)
    for row in body:
        table.add_row(*(escape(c) for c in row))
    Console(width=max(140, len(title))).print(table)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", default="exp1", help="experiment name (default: exp1)")
    parser.add_argument("--policy", default="drdv", help="drdv, or a trained row (mlp, gru60, ...) read from "
                        "--results-dir (default: drdv)")
    parser.add_argument("--results-dir", type=Path, default=Path("results"),
                        help="where trained policies and DR/DV tunings are read (default: results)")
    parser.add_argument("--episodes", type=int, default=10_000, help="episodes of the batched run")
    parser.add_argument("--single-episodes", type=int, default=50,
                        help="episodes run one at a time through LanderEnv")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, metavar="PATH",
                        help="also write the figures as JSON (per case wall_s, episodes_per_s, env_steps_per_s, "
                             "plus the load average)")
    args = parser.parse_args(argv)
    code = io.code_version()  # the code that runs, before a commit can move HEAD
    if args.episodes < 1 or args.single_episodes < 1:
        parser.error("--episodes and --single-episodes must be >= 1")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    exp = experiments.get(args.experiment)
    try:
        controller = load_controller(exp, parse_policy(args.policy), args.results_dir)
    except UserError as exc:
        parser.error(str(exc))

    single = bench_single(exp, controller, args.single_episodes, args.seed)
    batched = bench_batched(exp, controller, args.episodes, args.seed)
    speedup = {k: (batched[k] / batched["wall_s"]) / (single[k] / single["wall_s"]) for k in ("episodes", "steps")}
    title = (f"{args.policy} on {exp.name}: batched run_episodes vs one-episode LanderEnv "
             f"(torch {torch.__version__}, {torch.get_num_threads()} threads)")
    print_table(title, [("(a) batched run_episodes", batched), ("(b) LanderEnv, one at a time", single)],
                speedup)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    print(f"peak RSS: {peak:,.1f} MiB")
    if args.json is not None:
        cases = [{"case": name, "episodes": r["episodes"], "wall_s": round(r["wall_s"], 4),
                  "episodes_per_s": round(r["episodes"] / r["wall_s"], 1),
                  "env_steps_per_s": round(r["steps"] / r["wall_s"], 1)}
                 for name, r in (("batched", batched), ("single", single))]
        io.write_json(args.json, {"benchmark": "evaluation", "experiment": exp.name, "policy": args.policy,
                                  "threads": torch.get_num_threads(), "loadavg_1_5_15": list(os.getloadavg()),
                                  "speedup_batched_vs_single": speedup, "code": code, "cases": cases})
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
