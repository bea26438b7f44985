"""The commands that show results: list, table, plot and report."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.table import Table as RichTable

from gnc_meta import experiments
from gnc_meta.cli.common import (
    POLICY,
    RESULTS_DIR,
    STEPS,
    UserError,
    check_not_a_file,
    check_seed,
    console,
    get_experiment,
    positive,
    print_tables,
    resolve_policy,
    unique,
    user_errors,
)

commands = typer.Typer()


@commands.command("list")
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


@commands.command()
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
    from gnc_meta.reporting import tables

    check_not_a_file(results_dir)
    specs = [get_experiment(name) for name in unique(experiment)]
    for spec in specs:  # every file a table reads checked before anything is printed
        tables.gru_init_notes(tables.build(spec, results_dir)[0], spec, results_dir)
        if seeds:
            tables.seed_spread(spec, results_dir)
    for spec in specs:
        print_tables(spec, results_dir, latex, csv)
        if seeds:
            print_seed_spread(spec, results_dir, csv)


def print_seed_spread(spec, results_dir: Path, csv: bool = False) -> None:
    from gnc_meta.common import layout
    from gnc_meta.reporting import tables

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


MAX_TRAJECTORIES = 1000


@commands.command()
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
    from gnc_meta import evaluation
    from gnc_meta.common import layout
    from gnc_meta.common.io import read_csv
    from gnc_meta.controllers import load_controller
    from gnc_meta.learning.train import CURVE_COLUMNS
    from gnc_meta.reporting import plots

    positive("--trajectories", trajectories)
    positive("--test-episodes", test_episodes)
    picked = sorted(set(episode)) if episode else list(range(min(trajectories, test_episodes)))
    if len(picked) > MAX_TRAJECTORIES:
        raise UserError(f"at most {MAX_TRAJECTORIES} trajectories in one figure, got {len(picked)}")
    if picked[0] < 0 or picked[-1] >= test_episodes:
        raise UserError(f"--episode must be a test episode from 0 to {test_episodes - 1}, got {picked[0] if picked[0] < 0 else picked[-1]}")
    check_seed(seed)
    spec = get_experiment(experiment)
    pid = resolve_policy(policy, steps, spec)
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


@commands.command()
@user_errors
def report(
    experiment: Optional[List[str]] = typer.Argument(
        None, help="Experiments to include (default: every experiment with something evaluated)."),
    results_dir: Path = RESULTS_DIR,
):
    """Write RESULTS_DIR/report/index.html and index.md: every experiment's tables with ours beside
    the paper's (ours marked where worse), seed spreads, training times and machines, links to
    every manifest, and the figures of `gnc-meta plot`. Static files: open index.html in a browser."""
    from gnc_meta.reporting import report as report_module

    check_not_a_file(results_dir)
    specs = [get_experiment(name) for name in unique(experiment)] if experiment else list(experiments.REGISTRY.values())
    console.print(f"wrote {report_module.write(specs, results_dir)}")
