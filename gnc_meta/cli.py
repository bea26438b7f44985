"""gnc-meta command line: thin typer commands over plain functions."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table as RichTable

import gnc_meta
from gnc_meta import experiments, plan  # plan: the test seed and tuning defaults, shared with reproduce
from gnc_meta.errors import UserError

app = typer.Typer(
    help="Reproduce the tables of Gaudet, Linares & Furfaro, 'Adaptive Guidance and Integrated "
         "Navigation with Reinforcement Meta-Learning', then change one thing and see what moves.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
console = Console()
err_console = Console(stderr=True)

RESULTS_DIR = typer.Option(Path("results"), "--results-dir", help="Where results, tables and checkpoints live.")


def user_errors(fn):
    """Turn a UserError into one line on stderr and exit code 2 (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except UserError as exc:
            # escape: a message may quote text in [brackets] (a path, a library's error), not markup
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None

    return wrapper


def _version(value: bool):
    if value:
        console.print(f"gnc-meta {gnc_meta.__version__}")
        raise typer.Exit()


@app.callback()
def main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="Print the version and exit.")):
    """gnc-meta: experiment runner for adaptive guidance with reinforcement meta-learning."""


def get_experiment(name: str):
    """A registered experiment or a variant NAME@key=value,... (experiments/variants.py)."""
    return experiments.get_variant(name)


def unique(names: list[str]) -> list[str]:
    """Names in the order given, each once (exp1 exp1 is exp1)."""
    return list(dict.fromkeys(names))


def check_not_a_file(results_dir: Path) -> None:
    """A --results-dir to read from that is a file, not a directory (a missing one reads as empty)."""
    if results_dir.exists() and not results_dir.is_dir():
        raise UserError(f"--results-dir {results_dir} is a file, not a directory of results")


def positive(name: str, value: int) -> int:
    if value <= 0:
        raise UserError(f"{name} must be a positive integer, got {value}")
    return value


def check_threads(value: int) -> int:
    """At least one thread, and no more than the cores this process may use: torch cannot
    start thousands of threads, and more threads than cores only slow it down."""
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if not 1 <= value <= cores:
        raise UserError(f"--threads must be from 1 to {cores} (the cores this process may use), got {value}")
    return value


def check_seed(value: int, name: str = "--seed") -> int:
    if not 0 <= value <= plan.MAX_SEED:
        raise UserError(f"{name} must be an integer from 0 to 2^63 - 1, got {value}")
    return value


@app.command("list")
def list_experiments():
    """List the experiments: name, description, policies and the paper tables each reproduces."""
    table = RichTable(title="gnc-meta experiments")
    # Names are what users type: never wrapped or cut, however narrow the terminal.
    table.add_column("name", no_wrap=True, min_width=max(map(len, experiments.REGISTRY)))
    for col in ("description", "policies", "reproduces"):
        table.add_column(col)
    for spec in experiments.REGISTRY.values():
        table.add_row(spec.name, spec.description, ", ".join(spec.policies), spec.reproduces)
    console.print(table)


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("episodes"), TimeElapsedColumn(), console=console, transient=False)


@app.command()
@user_errors
def evaluate(
    experiment: Optional[List[str]] = typer.Argument(
        None, help="Experiments to evaluate (default: every experiment with something to evaluate)."),
    policy: Optional[List[str]] = typer.Option(
        None, "--policy", "-p", help="drdv, mlp or gru<T> (repeatable; default: DR/DV and every trained policy found)."),
    episodes: int = typer.Option(10_000, "--episodes", "-n", help="Test episodes per policy (the paper: 10,000)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the test episodes (same seed: same episodes, same numbers)."),
    threads: int = typer.Option(1, "--threads", help="Torch CPU threads. One by default, so that the numbers do not "
                                "depend on the machine's load: on some CPUs the count changes a learned policy's last "
                                "bits (the committed rows used one). Two are up to 1.4x faster on an idle 2-core "
                                "machine and several times slower when other jobs share the cores."),
    policy_file: Optional[List[Path]] = typer.Option(
        None, "--policy-file", help="An agent trained elsewhere: a Stable-Baselines3 / sb3-contrib model (.zip) or a "
        "torch.export program (.pt2), see docs/ecosystem.md. Tested on the same episodes; its row is ext-<file stem>, "
        "beside the paper's rows (repeatable; alone, only these are evaluated). Such a file is code: "
        "loading it runs the Python objects it holds, so it is opened only with --trust-policy-file."),
    trust_policy_file: bool = typer.Option(
        False, "--trust-policy-file", help="Open the --policy-file files although loading them runs the code they "
        "hold (SB3 zips are cloudpickled objects; torch.export archives may hold pickles). Pass it only for files "
        "from a source you trust. gnc-meta's own policy.pt and checkpoint.pt files hold tensors only and are "
        "always safe to open."),
    test_noise: bool = typer.Option(
        False, "--test-noise", help="Act with each learned policy's trained exploration noise (its Gaussian with the "
        "learned log-variance, seeded from --seed) instead of the mean action, on the same test episodes; results "
        "go to .../<policy>/test-noise/, beside the deterministic test (the paper's tables: the mean). The authors "
        "tested exp6 both ways (REFERENCE)."),
    results_dir: Path = RESULTS_DIR,
):
    """Evaluate policies on test episodes; write per-episode results, a summary and a manifest
    under RESULTS_DIR/<experiment>/<policy>/ (training seed N >= 1: .../<policy>/seed<N>/; with
    --test-noise in their test-noise/ directory). Every training seed found is evaluated, all on
    the same test episodes."""
    from gnc_meta.controllers import available_policies, load_controller, trained_seeds
    from gnc_meta import layout
    from gnc_meta.guidance.catalog import parse_policy
    from gnc_meta.io import ensure_dir

    # Every check that needs no torch comes first (its import takes 1.5 to 2 s).
    positive("--episodes", episodes)
    check_seed(seed)
    check_threads(threads)
    specs = [get_experiment(name) for name in unique(experiment)] if experiment else list(experiments.REGISTRY.values())
    chosen = [parse_policy(p) for p in policy] if policy else None
    for pid in chosen or ():
        if pid.kind == "external":
            raise UserError(f"{pid.name} is the row of an agent trained elsewhere: give its file with "
                            "--policy-file FILE, and leave the row out of --policy")
    if policy_file and not experiment:
        raise UserError("--policy-file needs the experiment to test on, e.g. gnc-meta evaluate exp1 --policy-file FILE")
    if test_noise and (policy_file or any(not pid.learned for pid in chosen or ())):
        raise UserError("--test-noise tests gnc-meta's learned policies (mlp, gru<T>) with their exploration noise; "
                        "DR/DV and --policy-file agents have none")
    if policy_file:
        from gnc_meta.guidance.external import check_trusted

        for path in policy_file:
            check_trusted(path, trust_policy_file)
    ensure_dir(results_dir)
    jobs = []
    for spec in specs if policy or not policy_file else ():  # --policy-file alone: the external agents only
        names = [p.name for p in chosen] if chosen else available_policies(spec, results_dir)
        for name in names:
            pid = parse_policy(name)
            if test_noise and not pid.learned:  # the default rows: DR/DV has no noise to test with
                continue
            # Every training seed of the row, on the same test episodes; loaded up front,
            # so a missing or corrupt policy fails before any work.
            for train_seed in trained_seeds(results_dir, spec.name, pid) or [0]:
                jobs.append((spec, pid, train_seed, load_controller(spec, pid, results_dir, train_seed)))
    if policy_file:
        from gnc_meta.guidance.external import load_external, row_for

        jobs += [(spec, row_for(path), 0, load_external(path, spec.sim, trusted=True))
                 for spec in specs for path in policy_file]
    if not jobs:
        raise UserError("nothing to evaluate; train a policy first: gnc-meta train EXPERIMENT")
    import torch

    from gnc_meta import stages

    for spec in {spec.name: spec for spec, *_ in jobs}.values():
        stages.check_before_work(spec, episodes)
    for spec, pid, train_seed, _ in jobs:  # where each row's results go, before any work
        ensure_dir(layout.test_dir(results_dir, spec.name, pid.name, train_seed, test_noise))
    torch.set_num_threads(threads)
    for spec, pid, train_seed, controller in jobs:
        do_evaluate(spec, pid, episodes, seed, results_dir, controller, train_seed, test_noise)


@app.command()
@user_errors
def table(
    experiment: List[str] = typer.Argument(..., help="Experiment(s) whose tables to print."),
    latex: bool = typer.Option(False, "--latex", help="Print the LaTeX tables, and write them as --csv does."),
    csv: bool = typer.Option(False, "--csv", help="Write RESULTS_DIR/<experiment>/table.csv, table.tex and "
                             "table_manifest.json (and table_seeds.csv with --seeds)."),
    seeds: bool = typer.Option(False, "--seeds", help="Also show each of the paper's cells (mean and max of |r_f| "
                               "and |v_f|) over the training seeds: seed 0 (the table's row), the min / median / max, and "
                               "whether the paper's value is reached by all seeds, some, or none (systematic)."),
    results_dir: Path = RESULTS_DIR,
):
    """Print the paper's tables for an experiment (terminal |r| and |v|: mean, sigma, max) with
    our numbers beside the paper's."""
    check_not_a_file(results_dir)
    for name in unique(experiment):
        spec = get_experiment(name)
        print_tables(spec, results_dir, latex, csv)
        if seeds:
            print_seed_spread(spec, results_dir, csv)


def print_seed_spread(spec, results_dir: Path, csv: bool = False) -> None:
    from gnc_meta import layout, tables

    spread = tables.seed_spread(spec, results_dir)
    if spread.empty:
        console.print(f"[dim]{spec.name}: no learned row is evaluated yet; train one with "
                      f"gnc-meta run {spec.name} --policy mlp{escape(layout.dir_option(results_dir))}[/]",
                      highlight=False)
        return
    from rich import box

    rich_table = RichTable(box=box.SIMPLE_HEAD, padding=(0, 1), collapse_padding=True, pad_edge=False, title=f"{spec.name}: the paper's cells over training seeds (same test episodes)\n"
                                 f"[dim]|r_f| in m, |v_f| in {spread['unit'].iloc[-1]}; reached: ours at or below the "
                                 "paper's for all seeds, some, or none (systematic)[/]")
    for column in ("policy", "cell", "seeds", "seed 0", "min / median / max", "paper", "reached"):
        rich_table.add_column(column, justify="left" if column in ("policy", "cell", "reached") else "right",
                              no_wrap=True)
    for _, row in spread.iterrows():
        spread_text = " / ".join(tables.fmt_cell(row, row[k]) for k in ("min", "median", "max"))
        style = "bold red" if row["reached"] == tables.REACHED[2] else ""
        rich_table.add_row(row.name, row["cell"], str(len(row["seeds"].split(","))),
                           tables.fmt_cell(row, row["seed0"]), spread_text, tables.fmt_cell(row, row["paper"]),
                           f"[{style}]{row['reached']}[/]" if style else row["reached"])
    console.print(rich_table)
    counts = spread["reached"].value_counts()
    console.print("cells: " + ", ".join(f"{counts.get(k, 0)} {k}" for k in tables.REACHED), highlight=False)
    if csv:
        console.print(f"wrote {tables.write_seed_spread(spec, spread, results_dir)}")


def print_tables(spec, results_dir: Path, latex: bool = False, csv: bool = False) -> None:
    from gnc_meta import layout, tables

    built = tables.build(spec, results_dir)
    for t in built:
        if not t.frame["episodes"].notna().any():  # a test mode not evaluated yet: its hint below
            continue
        counts = sorted({int(n) for n in t.frame["episodes"].dropna()})
        episodes = f"{counts[0]:,} episodes" if len(counts) == 1 else "episodes: " + ", ".join(f"{n:,}" for n in counts)
        rich_table = RichTable(title=f"{t.caption}\n[dim]ours ({episodes}) | paper[/]")
        rich_table.add_column("policy", no_wrap=True)
        for s in ("μ", "σ", "max"):
            rich_table.add_column(s, justify="right", no_wrap=True)
        for s in ("μ", "σ", "max"):
            rich_table.add_column(f"paper {s}", justify="right", style="cyan", no_wrap=True)
        for _, row in t.frame.iterrows():
            rich_table.add_row(row["label"], *(tables.fmt(row[f"ours_{s}"], t.decimals) for s in tables.STATS),
                               *(tables.fmt(row[f"paper_{s}"], t.decimals) for s in tables.STATS))
        console.print(rich_table)
    for t in built:
        if t.quantity != "position":
            continue
        mode = tables.MODE_NOTE[t.mode]
        if not t.frame["episodes"].notna().any():
            what, flag = ("test with exploration noise", " --test-noise") if t.mode == "noise" else ("test", "")
            console.print(f"[dim]{spec.name}: no {what} yet; run gnc-meta evaluate {spec.name}{flag}"
                          f"{escape(layout.dir_option(results_dir))}[/]", highlight=False)
            continue
        console.print(f"[dim]within the landing limits (bonus earned){mode}:[/] {tables.within_limits(t)}",
                      highlight=False)
        heights = tables.touchdown_heights(t)
        if heights:
            console.print(f"[dim]touchdown height above the shape model (m), mean / σ / min / max{mode}:[/] "
                          f"{heights}", highlight=False)
        for note in tables.not_landed_notes(t):
            console.print(f"[yellow]note[/] {note}{mode}", highlight=False)
    for note in tables.gru_init_notes(built[0], spec, results_dir):
        console.print(f"[yellow]note[/] {note}", highlight=False)
    if latex:
        console.print(tables.to_latex(spec, built), markup=False, highlight=False)
    if latex or csv:
        from gnc_meta import stages

        for path in stages.write_tables(spec, results_dir):
            console.print(f"wrote {path}")


# ----- training --------------------------------------------------------------

def resolve_policy(policy: Optional[str], steps: Optional[int]):
    """--policy mlp|gru|drdv with --steps T -> PolicyId (None: no policy chosen)."""
    from gnc_meta.guidance.catalog import PolicyId, parse_policy

    if steps is not None and steps < 1:
        raise UserError(f"--steps must be a positive integer (the GRU unroll length), got {steps}")
    if policy is None:
        return PolicyId("gru", steps) if steps is not None else None
    kind = policy.strip().lower()
    if kind == "gru":
        if steps is None:
            raise UserError("--policy gru needs --steps T (the unroll length, e.g. --steps 20)")
        return PolicyId("gru", steps)
    pid = parse_policy(kind)
    if pid.kind == "external":
        raise UserError(f"{pid.name} is the row of an agent trained elsewhere; gnc-meta only evaluates it "
                        "(gnc-meta evaluate EXPERIMENT --policy-file FILE)")
    if steps is not None and pid.kind != "gru":
        raise UserError(f"--steps applies to GRU policies only, not {pid.name}")
    return pid


def _train_progress(total_updates: int):
    from rich.progress import TaskProgressColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                    TextColumn("{task.fields[episodes]:>6} ep  {task.fields[rate]:.2f} upd/s"),
                    TimeRemainingColumn(), TextColumn("{task.fields[info]}"), console=console)


MAX_TRAIN_EPISODES = 100_000_000


def check_training_options(episodes: Optional[int], threads: int, seed: int) -> None:
    """The training options that need no torch to check (its import takes 1.5 to 2 s)."""
    if episodes is not None:
        positive("--episodes", episodes)
        if episodes > MAX_TRAIN_EPISODES:  # a typo: at this machine's speed, decades of training
            raise UserError(f"--episodes {episodes:,} is more than {MAX_TRAIN_EPISODES:,} training episodes; "
                            "the paper's budgets are 30,000 to 90,000")
    check_threads(threads)
    check_seed(seed)


def do_train(spec, pid, episodes: Optional[int], seed: int, resume: bool, restart: bool,
             results_dir: Path, threads: int, tensorboard: Optional[Path] = None):
    import time

    import torch

    from gnc_meta import stages
    from gnc_meta.learning import compiled
    from gnc_meta.learning.train import config_for, started_budget

    torch.set_num_threads(threads)
    if resume and episodes is None:  # continue to the end the training started with
        episodes = started_budget(results_dir, spec, pid, seed)
    cfg = config_for(pid, episodes, spec)  # for the progress bar's length
    board = None
    if tensorboard is not None:
        from gnc_meta.learning.tensorboard import TensorBoardLog, run_dir

        board = TensorBoardLog(run_dir(tensorboard, spec.name, pid.name, seed))
    start = time.perf_counter()
    with _train_progress(cfg.updates) as bar:
        # Until the first update, say what the wait is for (gnc_meta.learning.compiled).
        first = "compiling the rollout step (torch.compile, once)..." if compiled.wanted(cfg.updates) else ""
        task = bar.add_task(f"train {spec.name} {pid.name}", total=cfg.updates, episodes=0, rate=0.0, info=first)

        def on_update(row):
            elapsed = time.perf_counter() - start
            info = (f"|r_f| {row['r_mean']:.1f}/{row['r_max']:.1f} m  |v_f| {row['v_mean']:.2f}/{row['v_max']:.2f} m/s  "
                    f"KL {row['kl']:.1e} clip {row['clip']:.3f}")
            bar.update(task, completed=row["update"], episodes=row["episodes"],
                       rate=bar.tasks[task].completed / max(elapsed, 1e-9), info=info)
            if board is not None:
                board.log(row)

        try:
            result = stages.train_row(spec, pid, seed, results_dir, episodes, resume, restart, on_update)
        except KeyboardInterrupt:
            err_console.print("interrupted: checkpoint saved; continue with --resume")
            raise typer.Exit(130) from None
        except UserError:  # refused before the first update: no empty bar above the error line
            if not bar.tasks[task].completed:
                bar.update(task, visible=False)
            raise
        finally:
            if board is not None:
                board.close()
    if result.skipped:
        console.print(f"{spec.name} {pid.name}: a finished checkpoint of this configuration exists "
                      f"({result.out_dir}); not retraining (pass --restart to retrain)")
    else:
        console.print(f"{spec.name} {pid.name}: {result.updates} updates, {result.episodes} episodes "
                      f"in {result.wall_s / 60:.1f} min -> {result.out_dir}")
    return result


def do_evaluate(spec, pid, episodes: int, seed: int, results_dir: Path, controller=None, train_seed: int = 0,
                test_noise: bool = False):
    """Test one trained seed of a row (`seed`: the test episodes; `train_seed`: which policy)."""
    from gnc_meta import stages
    from gnc_meta.controllers import load_controller

    controller = controller or load_controller(spec, pid, results_dir, train_seed)
    with _progress() as bar:
        name = pid.name + (f" (training seed {train_seed})" if train_seed else "") + (
            " with exploration noise" if test_noise else "")
        task = bar.add_task(f"{spec.name} {name}", total=episodes)
        result = stages.evaluate_row(spec, pid, episodes, seed, results_dir, controller, train_seed,
                                     on_step=lambda k: bar.advance(task, k), test_noise=test_noise)
    s = result.summary
    console.print(
        f"  |r_f| {s['position_m']['mean']:.2f}/{s['position_m']['sigma']:.2f}/{s['position_m']['max']:.2f} m  "
        f"|v_f| {s['velocity_mps']['mean']:.3f}/{s['velocity_mps']['sigma']:.3f}/{s['velocity_mps']['max']:.3f} m/s  "
        f"success {100 * s['success_rate']:.1f} %  ({result.wall_s:.1f} s, {episodes / result.wall_s:,.0f} episodes/s)")
    return result


TRAIN_EPISODES = typer.Option(None, "--episodes", help="Training budget in episodes (default: the paper's for "
                              "the experiment: 30,000, or 60,000 to 90,000 for the sensor experiments).")
SEED = typer.Option(0, "--seed", help="Training seed. Seed 0 is the table's row (RESULTS_DIR/<experiment>/<policy>/); "
                    "seed N >= 1 goes to .../<policy>/seed<N>/. Every seed is tested on the same test episodes.")
STEPS = typer.Option(None, "--steps", help="The GRU (meta-RL) policy whose recurrent layer is unrolled T steps in training (implies --policy gru).")
POLICY = typer.Option(None, "--policy", help="mlp (the paper's RL), gru (with --steps) or drdv.")
RESUME = typer.Option(False, "--resume", help="Continue an interrupted training from its last checkpoint, to the "
                      "budget it started with (or to a larger --episodes).")
RESTART = typer.Option(False, "--restart", help="Discard an existing checkpoint and train from scratch.")
THREADS = typer.Option(1, "--threads", help="Torch CPU threads (1 is fastest for these small networks). "
                       "--resume keeps the count the training started with, for an exact resume.")
EVAL_EPISODES = typer.Option(10_000, "--eval-episodes", help="Test episodes after training (the paper: 10,000).")


@app.command("train")
@user_errors
def train_command(
    experiment: str = typer.Argument(..., help="Experiment to train on."),
    policy: Optional[str] = POLICY, steps: Optional[int] = STEPS, episodes: Optional[int] = TRAIN_EPISODES,
    seed: int = SEED, resume: bool = RESUME, restart: bool = RESTART, threads: int = THREADS,
    tensorboard: Optional[Path] = typer.Option(None, "--tensorboard", help="Also log every update's learning-curve "
                                               "statistics for TensorBoard under DIR/<experiment>/<policy> "
                                               "(needs pip install tensorboard)."),
    results_dir: Path = RESULTS_DIR,
):
    """Train one policy (no evaluation). Checkpoints go to RESULTS_DIR/<experiment>/<policy>/
    (training seed N >= 1: RESULTS_DIR/<experiment>/<policy>/seed<N>/). Trainings of 100 updates
    or more compile their rollout step with torch.compile first (5 to 35 s; GNC_META_COMPILE=0:
    never)."""
    check_training_options(episodes, threads, seed)  # before torch is imported
    spec = get_experiment(experiment)
    pid = resolve_policy(policy, steps)
    if pid is None:
        raise UserError("choose a policy: --policy mlp, or --steps T for a T-step GRU")
    do_train(spec, pid, episodes, seed, resume, restart, results_dir, threads, tensorboard)


run_app = typer.Typer(help="Train, evaluate and tabulate one paper experiment (one subcommand per experiment).",
                      no_args_is_help=True)
app.add_typer(run_app, name="run")


def run_experiment(spec, policy, steps, episodes, seed, resume, restart, threads, eval_episodes, results_dir):
    """Train (if needed) and evaluate the chosen policy, or every row of the paper's table; refresh the table."""
    from gnc_meta.guidance.catalog import parse_policy

    positive("--eval-episodes", eval_episodes)
    check_training_options(episodes, threads, seed)  # before torch is imported
    pid = resolve_policy(policy, steps)
    from gnc_meta import layout, stages
    from gnc_meta.io import ensure_dir
    from gnc_meta.learning.train import check_resume_restart

    check_resume_restart(resume, restart)
    rows = [pid] if pid is not None else [parse_policy(name) for name in spec.policies]
    stages.check_before_work(spec, eval_episodes)  # before hours of training, not after
    for row in rows:
        ensure_dir(layout.seed_dir(results_dir, spec.name, row.name, seed if row.learned else 0))
    for row in rows:
        if row.learned:
            do_train(spec, row, episodes, seed, resume, restart, results_dir, threads)
        do_evaluate(spec, row, eval_episodes, plan.TEST_SEED, results_dir, train_seed=seed if row.learned else 0)
    stages.write_tables(spec, results_dir)
    print_tables(spec, results_dir)


def _register_run(spec):
    """Add `gnc-meta run NAME` with the shared options plus the experiment's physics options."""
    import inspect

    from gnc_meta.experiments.variants import SIM_OPTIONS, variant

    name = spec.name

    def command(policy, steps, episodes, seed, resume, restart, threads, eval_episodes, results_dir, **extra):
        run_experiment(variant(experiments.get(name), **extra), policy, steps, episodes, seed, resume, restart,
                       threads, eval_episodes, results_dir)

    shared = {"policy": (POLICY, Optional[str]), "steps": (STEPS, Optional[int]),
              "episodes": (TRAIN_EPISODES, Optional[int]), "seed": (SEED, int), "resume": (RESUME, bool),
              "restart": (RESTART, bool), "threads": (THREADS, int), "eval_episodes": (EVAL_EPISODES, int),
              "results_dir": (RESULTS_DIR, Path)}
    # A range (LOW..HIGH) or a choice arrives as text; variant() parses and checks it.
    shared |= {key: (typer.Option(None, "--" + key.replace("_", "-"), help=SIM_OPTIONS[key].help),
                     Optional[float] if SIM_OPTIONS[key].kind == "number" else Optional[str])
               for key in spec.options}
    command.__signature__ = inspect.Signature([
        inspect.Parameter(key, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)
        for key, (default, annotation) in shared.items()])
    command.__name__ = f"run_{name}"
    command.__doc__ = (f"{spec.description}. Reproduces {spec.reproduces}. With no policy chosen, trains and "
                       "evaluates every row of the paper's table.")
    run_app.command(name)(user_errors(command))


for _spec in experiments.REGISTRY.values():  # one `run` subcommand per registered experiment
    _register_run(_spec)


MAX_TRAJECTORIES = 1000


@app.command()
@user_errors
def plot(
    experiment: str = typer.Argument(..., help="Experiment whose policy to plot."),
    policy: Optional[str] = POLICY, steps: Optional[int] = STEPS,
    trajectories: int = typer.Option(8, "--trajectories", help="Number of test episodes to draw (the first ones)."),
    episode: Optional[List[int]] = typer.Option(
        None, "--episode", help="Draw these test episodes instead (repeatable; the `episode` column of "
        "episodes.csv.gz, e.g. the misses)."),
    test_episodes: int = typer.Option(10_000, "--test-episodes", help="Size of the test set the episodes come from "
                                      "(the evaluation's --episodes: the draws of a batch depend on its size)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the test episodes (the evaluation's --seed)."),
    results_dir: Path = RESULTS_DIR,
):
    """Write the learning curves (PNG, like the paper's figures) and closed-loop trajectories of
    some of a policy's test episodes to RESULTS_DIR/<experiment>/<policy>/."""
    from gnc_meta import evaluation, layout, plots
    from gnc_meta.controllers import load_controller
    from gnc_meta.io import read_csv
    from gnc_meta.learning.train import CURVE_COLUMNS

    positive("--trajectories", trajectories)
    positive("--test-episodes", test_episodes)
    picked = sorted(set(episode)) if episode else list(range(min(trajectories, test_episodes)))
    if len(picked) > MAX_TRAJECTORIES:
        raise UserError(f"at most {MAX_TRAJECTORIES} trajectories in one figure, got {len(picked)}")
    if picked[0] < 0 or picked[-1] >= test_episodes:
        raise UserError(f"--episode must be a test episode from 0 to {test_episodes - 1}, got {picked[0] if picked[0] < 0 else picked[-1]}")
    check_seed(seed)
    spec = get_experiment(experiment)
    pid = resolve_policy(policy, steps)
    if pid is None:
        raise UserError("choose a policy: --policy mlp|drdv, or --steps T for a T-step GRU")
    out_dir = layout.row_dir(results_dir, spec.name, pid.name)
    written = []
    if pid.learned:
        curve_path = out_dir / layout.CURVE_FILE
        if not curve_path.exists():
            raise UserError(f"no learning curve at {curve_path}; run: gnc-meta train {spec.name} "
                            + (f"--steps {pid.steps}" if pid.steps else f"--policy {pid.kind}")
                            + layout.dir_option(results_dir))
        curve = read_csv(curve_path, CURVE_COLUMNS, fix="delete it and train again with --restart")
        written.append(plots.save(plots.learning_curves(curve, f"{spec.name} {pid.label}"),
                                  out_dir / layout.CURVE_PLOT_FILE))
    controller = load_controller(spec, pid, results_dir)
    traj = evaluation.trajectories(spec.sim, controller, picked, seed, of=test_episodes)
    which = (f"test episodes {', '.join(map(str, picked))}" if episode and len(picked) <= 6
             else f"{len(picked)} test episodes")
    written.append(plots.save(plots.trajectories(traj, f"{spec.name} {pid.label}: {which}"),
                              out_dir / layout.TRAJECTORY_PLOT_FILE))
    for path in written:
        console.print(f"wrote {path}")


@app.command()
@user_errors
def report(
    experiment: Optional[List[str]] = typer.Argument(
        None, help="Experiments to include (default: every experiment with something evaluated)."),
    results_dir: Path = RESULTS_DIR,
):
    """Write RESULTS_DIR/report/index.html and index.md: every experiment's tables with ours beside
    the paper's (ours marked where worse), seed spreads, training times and machines, links to
    every manifest, and the figures of `gnc-meta plot`. Static files: open index.html in a browser."""
    from gnc_meta import report as report_module

    check_not_a_file(results_dir)
    specs = [get_experiment(name) for name in unique(experiment)] if experiment else list(experiments.REGISTRY.values())
    console.print(f"wrote {report_module.write(specs, results_dir)}")


@app.command("tune-drdv")
@user_errors
def tune_drdv(
    experiment: str = typer.Argument(..., help="Experiment whose DR/DV nominal gravity to tune (exp5, asteroid)."),
    episodes: int = typer.Option(plan.TUNE_EPISODES, "--episodes", "-n", help="Tuning episodes per candidate value (a fixed set)."),
    low: float = typer.Option(plan.TUNE_LOW, "--low", help="Smallest nominal |g| tried [m/s^2]."),
    high: float = typer.Option(plan.TUNE_HIGH, "--high", help="Largest nominal |g| tried [m/s^2]."),
    results_dir: Path = RESULTS_DIR,
):
    """Find the nominal gravity that DR/DV should use in its t_go equation (a log grid, then a
    finer one around the best, on a fixed set of episodes); save it so `evaluate` uses it."""
    from gnc_meta import stages

    positive("--episodes", episodes)
    if not 0 < low < high < float("inf"):
        raise UserError(f"need 0 < --low < --high, both finite [m/s^2], got {low:g} and {high:g}")
    spec = experiments.get(experiment)
    if spec.drdv is None:
        raise UserError(f"{spec.name} has no DR/DV baseline to tune")
    if spec.sim.asteroid is None:
        raise UserError(f"{spec.name} is a Mars experiment: DR/DV uses the true Mars gravity there, nothing to tune")

    def show(g, entry):
        console.print(f"  |g| = {g:.5f} m/s^2: score {entry['score']:.3f}  |r_f| {entry['position_mean_m']:.2f} m  "
                      f"|v_f| {100 * entry['velocity_mean_mps']:.1f} cm/s  success {100 * entry['success_rate']:.1f} %")

    from gnc_meta import io, layout

    io.ensure_dir(layout.tuning_path(results_dir, spec.name).parent)  # before the grid, not after
    record, path = stages.tune_drdv(spec, episodes, low, high, results_dir, on_value=show)
    console.print(f"best nominal |g| = {record['best_gravity_mps2']:.5f} m/s^2 -> {path}")


from gnc_meta import cli_exp3  # noqa: E402,F401  (experiment 3: dtm, altimeter-accuracy, run exp3 ...)
from gnc_meta import cli_exp6  # noqa: E402,F401  (experiment 6: shape import, run exp6 ...)
from gnc_meta import cli_reproduce  # noqa: E402,F401  (reproduce: the whole plan on Ray)

if __name__ == "__main__":  # pragma: no cover
    # Run as `python -m gnc_meta.cli`, this file is __main__, and the command modules above
    # registered on the app of the module gnc_meta.cli, a second copy: run that one.
    from gnc_meta.cli import app as registered_app

    sys.exit(registered_app())
