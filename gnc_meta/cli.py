"""gnc-meta command line: thin typer commands over plain functions."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table as RichTable

import gnc_meta
from gnc_meta import experiments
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
            err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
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


def positive(name: str, value: int) -> int:
    if value <= 0:
        raise UserError(f"{name} must be a positive integer, got {value}")
    return value


@app.command("list")
def list_experiments():
    """List the experiments: name, description, policies and the paper tables each reproduces."""
    table = RichTable(title="gnc-meta experiments")
    for col in ("name", "description", "policies", "reproduces"):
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
    results_dir: Path = RESULTS_DIR,
):
    """Evaluate policies on test episodes; write per-episode results, a summary and a manifest
    under RESULTS_DIR/<experiment>/<policy>/."""
    from gnc_meta import evaluation
    from gnc_meta.guidance.catalog import parse_policy
    from gnc_meta.guidance.loading import available_policies, load_controller
    from gnc_meta.io import ensure_dir, to_jsonable

    positive("--episodes", episodes)
    specs = [experiments.get(name) for name in experiment] if experiment else list(experiments.REGISTRY.values())
    chosen = [parse_policy(p) for p in policy] if policy else None
    ensure_dir(results_dir)
    jobs = []
    for spec in specs:
        names = [p.name for p in chosen] if chosen else available_policies(spec, results_dir)
        for name in names:
            jobs.append((spec, parse_policy(name), load_controller(spec, parse_policy(name), results_dir)))
    if not jobs:
        raise UserError("nothing to evaluate; train a policy first: gnc-meta train EXPERIMENT")
    for spec, pid, controller in jobs:
        with _progress() as bar:
            task = bar.add_task(f"{spec.name} {pid.name}", total=episodes)
            result = evaluation.evaluate(spec.sim, controller, episodes, seed,
                                         on_step=lambda k: bar.advance(task, k))
        config = {"experiment": spec.name, "policy": pid.name, "episodes": episodes, "seed": seed,
                  "sim": to_jsonable(spec.sim), "controller": to_jsonable(getattr(controller, "config", None))}
        evaluation.save(result, results_dir / spec.name / pid.name, config)
        s = result.summary
        console.print(
            f"  |r_f| {s['position_m']['mean']:.2f}/{s['position_m']['sigma']:.2f}/{s['position_m']['max']:.2f} m  "
            f"|v_f| {s['velocity_mps']['mean']:.3f}/{s['velocity_mps']['sigma']:.3f}/{s['velocity_mps']['max']:.3f} m/s  "
            f"success {100 * s['success_rate']:.1f} %  ({result.wall_s:.1f} s, "
            f"{episodes / result.wall_s:,.0f} episodes/s)")


@app.command()
@user_errors
def table(
    experiment: List[str] = typer.Argument(..., help="Experiment(s) whose tables to print."),
    latex: bool = typer.Option(False, "--latex", help="Also write RESULTS_DIR/<experiment>/table.tex and print it."),
    csv: bool = typer.Option(False, "--csv", help="Also write RESULTS_DIR/<experiment>/table.csv."),
    results_dir: Path = RESULTS_DIR,
):
    """Print the paper's tables for an experiment (terminal |r| and |v|: mean, sigma, max) with
    our numbers beside the paper's."""
    from gnc_meta import tables

    for name in experiment:
        spec = experiments.get(name)
        built = tables.build(spec, results_dir)
        for t in built:
            rich_table = RichTable(title=f"{t.caption}  [dim](ours | paper)[/]")
            rich_table.add_column("policy", no_wrap=True)
            for s in ("μ", "σ", "max"):
                rich_table.add_column(s, justify="right")
            for s in ("μ", "σ", "max"):
                rich_table.add_column(f"paper {s}", justify="right", style="cyan")
            rich_table.add_column("n", justify="right", style="dim")
            for _, row in t.frame.iterrows():
                rich_table.add_row(row["label"], *(tables._fmt(row[f"ours_{s}"], t.decimals) for s in tables.STATS),
                                   *(tables._fmt(row[f"paper_{s}"], t.decimals) for s in tables.STATS),
                                   "--" if row["episodes"] is None or row["episodes"] != row["episodes"]
                                   else f"{int(row['episodes']):,}")
            console.print(rich_table)
        if latex:
            path = tables.write_latex(spec, built, results_dir)
            console.print(tables.to_latex(spec, built), markup=False, highlight=False)
            console.print(f"wrote {path}")
        if csv:
            console.print(f"wrote {tables.write_csv(built, spec, results_dir)}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
