"""The commands that make a row: evaluate, train, run (train, evaluate and tabulate an experiment)
and tune-drdv."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from gnc_meta import experiments
from gnc_meta.controllers import train_option
from gnc_meta.cli.common import (
    EVAL_EPISODES,
    POLICY,
    RESTART,
    RESULTS_DIR,
    RESUME,
    SEED,
    STEPS,
    THREADS,
    TRAIN_EPISODES,
    UserError,
    check_seed,
    check_threads,
    check_training_options,
    console,
    err_console,
    get_experiment,
    plan,
    positive,
    print_tables,
    progress,
    resolve_policy,
    train_progress,
    unique,
    user_errors,
)

commands = typer.Typer()


@commands.command()
@user_errors
def evaluate(
    experiment: Optional[List[str]] = typer.Argument(
        None, help="Experiments to evaluate (default: every experiment with something to evaluate)."),
    policy: Optional[List[str]] = typer.Option(
        None, "--policy", "-p", help="drdv, drdv-pf (DR/DV on a particle filter, the sensor experiments; drdv-pf<N>: with N "
        "particles, its own row), mlp or gru<T> (repeatable; default: DR/DV and every trained policy found)."),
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
    train_seed: Optional[List[int]] = typer.Option(
        None, "--train-seed", help="Evaluate only the learned policies of these training seeds (repeatable; "
        "default: every training seed found), e.g. the one just trained."),
    results_dir: Path = RESULTS_DIR,
):
    """Evaluate policies on test episodes; write per-episode results, a summary and a manifest
    under RESULTS_DIR/<experiment>/<policy>/ (training seed N >= 1: .../<policy>/seed<N>/; with
    --test-noise in their test-noise/ directory). Every training seed found is evaluated, all on
    the same test episodes (--train-seed: only those)."""
    from gnc_meta.common import layout
    from gnc_meta.common.io import ensure_dir
    from gnc_meta.controllers import available_policies, load_controller, trained_seeds
    from gnc_meta.guidance.catalog import parse_policy
    from gnc_meta.guidance.filter_config import DEFAULT_PARTICLES, check_particles

    # Every check that needs no torch comes first (its import takes 1.5 to 2 s).
    positive("--episodes", episodes)
    check_seed(seed)
    for value in train_seed or ():
        check_seed(value, "--train-seed")
    check_threads(threads)
    specs = [get_experiment(name) for name in unique(experiment)] if experiment else list(experiments.REGISTRY.values())
    chosen = [parse_policy(p) for p in policy] if policy else None
    for pid in chosen or ():
        if pid.kind == "drdv-pf":  # episodes x particles must fit in memory at once
            check_particles(pid.particles or DEFAULT_PARTICLES, episodes)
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
        if test_noise:  # the default rows: DR/DV has no noise to test with
            names = [name for name in names if parse_policy(name).learned]
        # Every training seed of each row, on the same test episodes; loaded up front, so a
        # missing or corrupt policy fails before any work.
        found = lambda pid, spec=spec: trained_seeds(results_dir, spec.name, pid) or [0]  # noqa: E731
        rows = plan.row_seeds(names, found)
        if train_seed:
            rows = [(pid, s) for pid, s in rows if pid.learned and s in train_seed]
            if not rows:
                raise UserError(f"no trained policy of training seed {', '.join(map(str, sorted(set(train_seed))))} "
                                f"in {spec.name} under {results_dir}; train it first (gnc-meta train {spec.name} "
                                f"... --seed N{layout.dir_option(results_dir)}) or leave --train-seed out")
        jobs += [(spec, pid, seed, load_controller(spec, pid, results_dir, seed)) for pid, seed in rows]
    if policy_file:
        from gnc_meta.guidance.external import load_external, row_for

        jobs += [(spec, row_for(path), 0, load_external(path, spec.sim, trusted=True))
                 for spec in specs for path in policy_file]
    if not jobs:
        raise UserError("nothing to evaluate; train a policy first: gnc-meta train EXPERIMENT")
    import torch

    from gnc_meta.pipeline import stages

    for spec in {spec.name: spec for spec, *_ in jobs}.values():
        stages.check_before_work(spec, episodes)
    for spec, pid, train_seed, _ in jobs:  # where each row's results go, before any work
        ensure_dir(layout.test_dir(results_dir, spec.name, pid.name, train_seed, test_noise))
    torch.set_num_threads(threads)
    for spec, pid, train_seed, controller in jobs:
        do_evaluate(spec, pid, episodes, seed, results_dir, controller, train_seed, test_noise)


def interrupted_message(spec, pid, seed: int, results_dir: Path) -> str:
    """What an interrupted training left, truthfully: a checkpoint to resume, or nothing."""
    from gnc_meta.common import layout
    from gnc_meta.learning.train import started_update

    update = started_update(results_dir, spec, pid, seed)
    if update is None:
        return "interrupted before the first checkpoint: nothing saved; run the same command again to start over"
    command = f"gnc-meta train {spec.name} {train_option(pid)}" + (f" --seed {seed}" if seed else "")
    return (f"interrupted: checkpoint saved at update {update}; continue with {command} --resume"
            + layout.dir_option(results_dir))


def do_train(spec, pid, episodes: Optional[int], seed: int, resume: bool, restart: bool,
             results_dir: Path, threads: int, tensorboard: Optional[Path] = None):
    import time

    import torch

    from gnc_meta.learning import compiled
    from gnc_meta.learning.train import config_for, started_budget
    from gnc_meta.pipeline import stages

    torch.set_num_threads(threads)
    if resume and episodes is None:  # continue to the end the training started with
        episodes = started_budget(results_dir, spec, pid, seed)
    cfg = config_for(pid, episodes, spec)  # for the progress bar's length
    board = None
    if tensorboard is not None:
        from gnc_meta.learning.tensorboard import TensorBoardLog, run_dir

        board = TensorBoardLog(run_dir(tensorboard, spec.name, pid.name, seed))
    start = time.perf_counter()
    with train_progress(cfg.updates) as bar:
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
            err_console.print(interrupted_message(spec, pid, seed, results_dir), highlight=False, soft_wrap=True)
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
    from gnc_meta.controllers import load_controller
    from gnc_meta.pipeline import stages

    controller = controller or load_controller(spec, pid, results_dir, train_seed)
    with progress() as bar:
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


@commands.command("train")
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
    pid = resolve_policy(policy, steps, spec)
    if pid is None:
        raise UserError("choose a policy: --policy mlp, or --steps T for a T-step GRU")
    do_train(spec, pid, episodes, seed, resume, restart, results_dir, threads, tensorboard)


run_app = typer.Typer(help="Train, evaluate and tabulate one paper experiment (one subcommand per experiment).",
                      no_args_is_help=True)
commands.add_typer(run_app, name="run")


def run_experiment(spec, policy, steps, episodes, seed, resume, restart, threads, eval_episodes, results_dir):
    """Train (if needed) and evaluate the chosen policy, or every row of the paper's table; refresh the table."""

    positive("--eval-episodes", eval_episodes)
    check_training_options(episodes, threads, seed)  # before torch is imported
    pid = resolve_policy(policy, steps, spec)
    from gnc_meta.common import layout
    from gnc_meta.common.io import ensure_dir
    from gnc_meta.learning.train import check_resume_restart
    from gnc_meta.pipeline import stages

    check_resume_restart(resume, restart)
    jobs = plan.row_seeds([pid.name] if pid is not None else list(spec.policies), [seed])
    stages.check_before_work(spec, eval_episodes)  # before hours of training, not after
    for row, row_seed in jobs:
        ensure_dir(layout.seed_dir(results_dir, spec.name, row.name, row_seed))
    for row, row_seed in jobs:
        if row.learned:
            do_train(spec, row, episodes, row_seed, resume, restart, results_dir, threads)
        do_evaluate(spec, row, eval_episodes, plan.TEST_SEED, results_dir, train_seed=row_seed)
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


@commands.command("tune-drdv")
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
    from gnc_meta.pipeline import stages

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

    from gnc_meta.common import io, layout

    io.ensure_dir(layout.tuning_path(results_dir, spec.name).parent)  # before the grid, not after
    record, path = stages.tune_drdv(spec, episodes, low, high, results_dir, on_value=show)
    console.print(f"best nominal |g| = {record['best_gravity_mps2']:.5f} m/s^2 -> {path}")
