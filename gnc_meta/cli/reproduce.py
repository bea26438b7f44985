"""gnc-meta reproduce: plan every step of the chosen experiments' tables and run what is
not done on Ray, with a live view (gnc_meta.pipeline.plan, gnc_meta.pipeline.cluster)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import List, Optional

import typer
from rich.live import Live
from rich.markup import escape
from rich.table import Table as RichTable

from gnc_meta import experiments
from gnc_meta.cli.common import (
    RESULTS_DIR,
    console,
    err_console,
    positive,
    unique,
    user_errors,
)
from gnc_meta.common.errors import UserError
from gnc_meta.pipeline.plan import format_duration

commands = typer.Typer()
STATE_STYLE = {"done": "green", "run": "yellow", "resume": "cyan", "redo": "magenta"}  # plan.Planned.state


@commands.command()
@user_errors
def reproduce(
    experiment: Optional[List[str]] = typer.Argument(
        None, help="Experiments to reproduce (default: every experiment that reproduces a paper table)."),
    policy: Optional[List[str]] = typer.Option(
        None, "--policy", "-p", help="Only these rows: drdv, mlp or gru<T> (repeatable; default: every row of the "
        "experiments' tables)."),
    seeds: str = typer.Option("0", "--seeds", help="Training seeds of every learned row, e.g. 0,1,2 or 0-2 "
                              "(seed 0 is the table's row; the others give the spread of `table --seeds`)."),
    address: Optional[str] = typer.Option(None, "--address", help="An existing Ray cluster (host:port, or auto); "
                                          "default: start Ray here with one worker per core."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Local Ray workers, one step each "
                                          "(default: one per core; not with --address: a cluster has its own)."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Training budget of every training "
                                           "(default: each experiment's, the paper's)."),
    eval_episodes: int = typer.Option(10_000, "--eval-episodes", help="Test episodes per row (the paper: 10,000)."),
    verify: bool = typer.Option(False, "--verify", help="Also re-run every done evaluation in a scratch directory "
                                "and check that its summary comes out as the one on disk: byte for byte, or equal "
                                "to rounding (1e-12 relative)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan, with what is done and the estimated "
                                 "CPU time of the rest, and run nothing."),
    results_dir: Path = RESULTS_DIR,
):
    """Plan every DR/DV tuning, training, evaluation and table that the experiments' tables need,
    skip what is already done with unchanged inputs, and run the rest on Ray (this machine by
    default, a cluster with --address). Killed and run again, it continues: finished steps are
    skipped and interrupted trainings resume from their checkpoints."""
    from gnc_meta.pipeline import cluster, plan

    names = unique(experiment) if experiment else [s.name for s in experiments.REGISTRY.values() if s.paper]
    for name in names:
        experiments.get_variant(name)  # an unknown name fails here, with the valid ones
    seed_list = plan.parse_seeds(seeds)
    if episodes is not None:
        positive("--episodes", episodes)
    positive("--eval-episodes", eval_episodes)
    from gnc_meta.sim.spec import check_memory  # torch-free: before a dry run's plan and before Ray starts

    for name in names:
        check_memory(experiments.get_variant(name).sim, eval_episodes)
    if workers is not None:
        positive("--workers", workers)
        if address:
            raise UserError("--workers sets the local Ray workers; a cluster given with --address has its own")
    if policy:
        from gnc_meta.guidance.catalog import parse_policy

        policy = [parse_policy(p).name for p in policy]
    planned = plan.plan(names, seed_list, results_dir, episodes or 0, eval_episodes, policy, verify)
    todo = [p for p in planned if p.todo]
    parallel = workers or (1 if address else None) or _cores()
    if dry_run or not todo:
        console.print(plan_table(planned, parallel))
        if not todo:
            console.print("everything is up to date; nothing to run")
        return
    session = cluster.start(address, workers) if cluster.needs_ray(planned) else None  # bad address: fails here
    console.print(f"{len(todo)} of {len(planned)} steps to run, about "
                  f"{format_duration(sum(p.estimate_s for p in todo))} of CPU "
                  f"({'cluster ' + address if address else f'{parallel} local workers'})")
    view = ReproduceView(planned, parallel)
    with Live(view.render(), console=console, refresh_per_second=2, transient=False) as live:
        def on_event(event):
            view.update(event)
            if event.kind in ("done", "failed"):
                live.console.print(view.line(event), highlight=False)
            live.update(view.render())

        try:
            outcome = cluster.run(planned, results_dir, session, on_event)
        except KeyboardInterrupt:
            err_console.print("interrupted: finished steps are kept and trainings checkpointed; "
                              "run the same command again to continue")
            raise typer.Exit(130) from None
    if not console.is_terminal:
        console.print()  # the view's last frame ends without a newline in a log
    failed = {sid: out for sid, out in outcome.items() if out != "done"}
    for sid, out in failed.items():
        err_console.print(f"[red]{escape(sid)}[/]: {escape(str(out))}", highlight=False)
    if failed:
        raise typer.Exit(1)
    console.print(f"all {len(outcome)} steps done")


def _cores() -> int:
    import os

    return os.cpu_count() or 1


def plan_table(planned, parallel: int) -> RichTable:
    todo_s = sum(p.estimate_s for p in planned if p.todo)
    table = RichTable(title=f"reproduce: {sum(p.todo for p in planned)} of {len(planned)} steps to run, "
                            f"about {format_duration(todo_s)} of CPU, "
                            f"{format_duration(todo_s / parallel)} on {parallel} workers")
    for column in ("step", "state", "why", "CPU (est.)"):
        table.add_column(column, no_wrap=column != "why", justify="right" if column == "CPU (est.)" else "left")
    for p in planned:
        style = STATE_STYLE.get(p.state, "")
        table.add_row(p.step.id, f"[{style}]{p.state}[/]", p.reason,
                      format_duration(p.estimate_s) if p.todo else "")
    return table


class ReproduceView:
    """Done / running / queued, each running step's progress, and an ETA."""

    SHOWN_QUEUED = 8

    def __init__(self, planned, parallel: int):
        self.items = {p.step.id: p for p in planned if p.todo}
        self.state = {sid: "queued" for sid in self.items}
        self.started: dict[str, float] = {}
        self.progress: dict[str, dict] = {}
        self.parallel = parallel

    def update(self, event) -> None:
        if event.kind == "queued":
            return
        if event.kind == "start":
            self.state[event.step], self.started[event.step] = "running", time.monotonic()
        elif event.kind == "progress":
            self.progress.setdefault(event.step, {}).update(event.info)
        else:
            self.state[event.step] = event.kind

    def _remaining_s(self, sid: str) -> float:
        estimate = self.items[sid].estimate_s
        if self.state[sid] == "queued":
            return estimate
        if self.state[sid] != "running":
            return 0.0
        elapsed = time.monotonic() - self.started[sid]
        info = self.progress.get(sid, {})
        if info.get("total") and info.get("done"):
            return elapsed * (info["total"] - info["done"]) / info["done"]
        return max(estimate - elapsed, 0.0)

    def line(self, event) -> str:
        if event.kind == "done":
            took = event.info.get("wall_s")
            note = ", " + event.info["note"] if event.info.get("note") else ""
            return f"[green]done[/] {event.step}" + (f" ({format_duration(took)}{note})" if took else "")
        return f"[red]failed[/] {event.step}: {event.info.get('error', '')}"

    def render(self):
        from rich.text import Text

        counts = {s: list(self.state.values()).count(s) for s in ("done", "running", "queued", "failed")}
        eta = sum(self._remaining_s(sid) for sid in self.items) / self.parallel
        title = (f"done {counts['done']}  running {counts['running']}  queued {counts['queued']}  "
                 f"failed {counts['failed']}")
        if not counts["running"] and not counts["queued"]:
            return Text(title)
        table = RichTable(title=f"{title}   ETA about {format_duration(eta)}")
        for column in ("step", "state", "progress", "note"):
            table.add_column(column, no_wrap=True)
        running = [sid for sid, state in self.state.items() if state == "running"]
        queued = [sid for sid, state in self.state.items() if state == "queued"]
        for sid in running + queued[:self.SHOWN_QUEUED]:
            state = self.state[sid]
            info = self.progress.get(sid, {})
            progress = (f"{info['done']:,}/{info['total']:,} {'updates' if sid.startswith('train') else 'episodes'}"
                        if info.get("total") else "")
            table.add_row(sid, state, progress, info.get("note", ""))
        if len(queued) > self.SHOWN_QUEUED:
            table.add_row(f"... and {len(queued) - self.SHOWN_QUEUED} more queued", "", "", "")
        return table

