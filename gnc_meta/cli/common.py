"""What every command module shares: the consoles, the one-line user-error contract, option
checks that need no torch, the shared typer options, and the tables printer. Command modules
import only this module of the command line (main.py imports them)."""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table as RichTable

from gnc_meta import experiments
from gnc_meta.common.errors import UserError
from gnc_meta.pipeline import (
    plan,  # the test seed and seed bounds, shared with reproduce
)

console = Console()
err_console = Console(stderr=True)

class Refused:
    """An option value refused while typer parsed it, reported by user_errors in one line (a
    parser's own error would be typer's multi-line box)."""

    def __init__(self, message: str):
        self.message = message


def _results_dir(text) -> Path | Refused:
    from gnc_meta.common.io import check_dir_option

    try:
        return Path(check_dir_option(str(text), "--results-dir"))
    except UserError as exc:
        return Refused(str(exc))


RESULTS_DIR = typer.Option(Path("results"), "--results-dir", parser=_results_dir, metavar="DIR",
                           help="Where results, tables and checkpoints live.")


def user_errors(fn):
    """Turn a UserError into one line on stderr and exit code 2 (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            refused = [value for value in kwargs.values() if isinstance(value, Refused)]
            if refused:
                raise UserError(refused[0].message)
            return fn(*args, **kwargs)
        except UserError as exc:
            # escape: a message may quote text in [brackets] (a path, a library's error), not markup
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None

    return wrapper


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


def progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("episodes"), TimeElapsedColumn(), console=console, transient=False)


def max_unroll(spec) -> int:
    """The longest GRU unroll worth having: an episode's most navigation steps (the time limit over
    the navigation period, plus the first step). A longer unroll trains the same policy as this
    one (every episode is one chunk) but pads every rollout to T steps: 10^8 steps would need
    tens of GB before the first update."""
    sim = spec.sim
    return math.ceil(sim.termination.time_limit_s / sim.integration.nav_period_s - 1e-9) + 1


def resolve_policy(policy: Optional[str], steps: Optional[int], spec=None):
    """--policy mlp|gru|drdv with --steps T -> PolicyId (None: no policy chosen); with `spec`,
    a T beyond the experiment's longest episode (max_unroll) is refused."""
    pid = _resolve_policy(policy, steps)
    if spec is not None and pid is not None and pid.kind == "gru" and pid.steps > max_unroll(spec):
        raise UserError(f"--steps {pid.steps:,} is longer than {spec.name}'s longest episode, {max_unroll(spec):,} "
                        f"navigation steps; use --steps {max_unroll(spec):,} or less")
    return pid


def _resolve_policy(policy: Optional[str], steps: Optional[int]):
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


def train_progress(total_updates: int):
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


def print_tables(spec, results_dir: Path, latex: bool = False, csv: bool = False) -> None:
    from gnc_meta.common import layout
    from gnc_meta.reporting import tables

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
        console.print(f"[dim]landed (touchdown, within the limits or not){mode}:[/] {tables.landed_shares(t)}",
                      highlight=False)
        heights = tables.touchdown_heights(t)
        if heights:
            console.print(f"[dim]touchdown height above the shape model (m), mean / σ / min / max{mode}:[/] "
                          f"{heights}", highlight=False)
        navigation = tables.navigation_errors(t)
        if navigation:
            console.print(f"[dim]navigation error |r_hat - r|, |v_hat - v|, mean at the end / RMS over the descent"
                          f"{mode}:[/] {navigation}", highlight=False)
        for note in tables.not_landed_notes(t):
            console.print(f"[yellow]note[/] {note}{mode}", highlight=False)
    for note in tables.gru_init_notes(built[0], spec, results_dir):
        console.print(f"[yellow]note[/] {note}", highlight=False)
    if latex:
        console.print(tables.to_latex(spec, built), markup=False, highlight=False)
    if latex or csv:
        from gnc_meta.pipeline import stages

        for path in stages.write_tables(spec, results_dir):
            console.print(f"wrote {path}")
