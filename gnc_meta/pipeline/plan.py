"""The plan of `gnc-meta reproduce`: every step the chosen experiments' tables need (tune
DR/DV, train, evaluate, write the tables), which of them are already done, and what the
rest should cost. Pure bookkeeping over the results directory; `gnc_meta.pipeline.cluster` runs it.

A step is done when what it wrote was made from the inputs it would use now:
- train: a finished checkpoint whose identity (experiment, policy, seed, training and
  simulator configuration) equals this one's, the test `gnc-meta train` itself applies
  before skipping. An unfinished one of the same identity is resumed.
- evaluate: a summary whose manifest names the same test episodes (count and seed), the
  same simulator configuration and the same policy: the sha256 of the policy file for a
  learned row, the controller's configuration (tuned gravity included) for DR/DV.
- tune: a tuning.json for the experiment.
- table: a table_manifest.json naming exactly the summaries on disk, by sha256.
- verify (with --verify): never done; it re-runs a done evaluation in a scratch directory
  and checks that the summary comes out as the one on disk (byte for byte, or equal to rounding).

The code version is recorded in every manifest but is not an input here: a step is not
redone because a commit changed something it does not use. After a change that does
affect results, rerun the step with its own command (`gnc-meta train ... --restart`).
"""

from __future__ import annotations

import json
import statistics
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from gnc_meta import experiments
from gnc_meta.common import io, layout
from gnc_meta.common.errors import UserError
from gnc_meta.guidance.catalog import PolicyId, parse_policy

TEST_EPISODES = 10_000  # the paper's test set per row
TEST_SEED = 0  # the test episodes of every row and every training seed (`run` and `reproduce`)
TUNE_EPISODES, TUNE_LOW, TUNE_HIGH = 1000, 1e-4, 0.1  # gnc-meta tune-drdv's defaults (and reproduce's)
DEFAULT_TRAIN_S_PER_EPISODE = 0.08  # when no committed training says better (a GRU-60 here)
DEFAULT_EVALUATE_S = 20.0
TUNE_S, TABLE_S = 60.0, 1.0

KINDS = ("tune", "train", "evaluate", "verify", "table")


@dataclass(frozen=True)
class Step:
    """One unit of work; its id names it in the plan, the view and the logs."""
    kind: str  # one of KINDS
    experiment: str  # a registered name or a variant NAME@key=value
    policy: str = ""  # "" for tune and table
    seed: int = 0  # the training seed (the row's directory); tests always use TEST_SEED
    train_episodes: int = 0  # train: the budget in episodes (0: the experiment's)
    test_episodes: int = 0  # evaluate and verify: the number of test episodes
    needs: tuple[str, ...] = ()  # ids of the steps that must finish first

    @property
    def id(self) -> str:
        parts = [self.kind, self.experiment] + ([self.policy] if self.policy else [])
        return " ".join(parts) + (f" seed{self.seed}" if self.kind in ("train", "evaluate", "verify") else "")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Step":
        return cls(**{**data, "needs": tuple(data["needs"])})


@dataclass
class Planned:
    step: Step
    state: str  # "done", "run", "resume" (a checkpoint of this training exists) or "redo" (stale output)
    reason: str
    estimate_s: float  # CPU seconds, one thread
    progress: dict = field(default_factory=dict)  # filled while running

    @property
    def todo(self) -> bool:
        return self.state != "done"


MAX_SEED = 2**63 - 1  # torch generators take 64 bits; training also seeds with seed + 1,000,003
MAX_SEEDS = 100  # training seeds in one plan: each is a full set of trainings (hours of CPU)


def parse_seeds(text: str) -> list[int]:
    """'0,1,2' or '0-2' -> [0, 1, 2]."""
    seeds: set[int] = set()
    for part in (p.strip() for p in text.split(",")):
        try:
            low, high = (int(x) for x in part.split("-", 1)) if "-" in part[1:] else (int(part),) * 2
        except ValueError:
            raise UserError(f"--seeds takes training seeds like 0,1,2 or 0-2, got {text!r}") from None
        if high < low:
            raise UserError(f"--seeds: a range goes from low to high, like 0-2, got {part!r}")
        if low < 0 or high > MAX_SEED:
            raise UserError(f"--seeds must be integers from 0 to 2^63 - 1, got {text!r}")
        if high - low + 1 + len(seeds) > MAX_SEEDS:
            raise UserError(f"--seeds names more than {MAX_SEEDS} training seeds ({text!r}); each is a full "
                            "set of trainings, so ask for fewer")
        seeds.update(range(low, high + 1))
    return sorted(seeds)


def row_seeds(names: list[str], seeds: list[int] | Callable[[PolicyId], list[int]]) -> list[tuple[PolicyId, int]]:
    """The (row, training seed) pairs that `evaluate`, `run` and `reproduce` work on, in order:
    each row in `names` with every training seed in `seeds` (or `seeds(row)`, e.g. the seeds
    found on disk) if it is learned, once with seed 0 if it is not (DR/DV is not trained)."""
    pairs = []
    for name in names:
        pid = parse_policy(name)
        for seed in (seeds(pid) if callable(seeds) else seeds) if pid.learned else [0]:
            pairs.append((pid, seed))
    return pairs


def steps_for(names: list[str], seeds: list[int], train_episodes: int = 0,
              test_episodes: int = TEST_EPISODES, policies: list[str] | None = None,
              verify: bool = False) -> list[Step]:
    """Every step the tables of `names` need (only the rows in `policies`, when given),
    dependencies before their dependents; with `verify`, a verify step after each evaluation."""
    steps: list[Step] = []
    for name in names:
        spec = experiments.get_variant(name)
        rows = [p for p in spec.policies if policies is None or p in policies]
        if policies and not rows:
            raise UserError(f"{spec.name} has no row {' or '.join(policies)}; its rows: {', '.join(spec.policies)}")
        evaluations: list[str] = []
        tune = None
        if spec.drdv is not None and spec.sim.asteroid is not None and "drdv" in rows:
            tune = Step("tune", spec.name)
            steps.append(tune)
        for pid, seed in row_seeds(rows, seeds):
            if pid.learned:
                train = Step("train", spec.name, pid.name, seed, train_episodes=train_episodes)
                steps.append(train)
                needs = (train.id,)
            else:
                needs = (tune.id,) if tune else ()
            evaluate = Step("evaluate", spec.name, pid.name, seed, test_episodes=test_episodes, needs=needs)
            steps.append(evaluate)
            evaluations.append(evaluate.id)
            if verify:
                steps.append(Step("verify", spec.name, pid.name, seed, test_episodes=test_episodes,
                                  needs=(evaluate.id,)))
        steps.append(Step("table", spec.name, needs=tuple(evaluations)))
    return steps


def plan(names: list[str], seeds: list[int], results_dir: Path, train_episodes: int = 0,
         test_episodes: int = TEST_EPISODES, policies: list[str] | None = None,
         verify: bool = False) -> list[Planned]:
    """The steps with their state and estimated cost; a step whose input is redone is redone."""
    steps = steps_for(names, seeds, train_episodes, test_episodes, policies, verify)
    costs = _training_costs(results_dir)
    planned: dict[str, Planned] = {}
    for step in steps:
        upstream_todo = [planned[n].step.id for n in step.needs
                         if planned[n].todo and planned[n].step.kind != "verify"]
        if step.kind == "verify" and upstream_todo:
            state, reason = "done", "nothing to compare: evaluated in this run"
        elif upstream_todo and step.kind != "table":
            state, reason = "run", _after(upstream_todo)
        else:
            state, reason = CHECKS[step.kind](step, results_dir)
            if upstream_todo:  # a table whose rows change is rewritten
                state, reason = "run", _after(upstream_todo)
        planned[step.id] = Planned(step, state, reason, _estimate(step, state, results_dir, costs))
    return list(planned.values())


def _after(ids: list[str]) -> str:
    """'after train', 'after 3 evaluations': why a step runs when something it needs does."""
    kinds = sorted({sid.split()[0] for sid in ids})
    return f"after {ids[0].split()[0]}" if len(ids) == 1 else f"after {len(ids)} steps ({', '.join(kinds)})"


# ----- is a step done? ---------------------------------------------------------

def _spec_and_policy(step: Step):
    return experiments.get_variant(step.experiment), parse_policy(step.policy) if step.policy else None


def train_config(step: Step):
    from gnc_meta.learning.train import config_for

    spec, pid = _spec_and_policy(step)
    return config_for(pid, step.train_episodes or None, spec)


def damaged_file(directory: Path, manifest_name: str) -> str:
    """Why the files a manifest lists (with their sha256) cannot be trusted: the manifest is
    unreadable, or a file is missing or not the one it recorded (truncated, say); "" if fine."""
    try:
        listed = json.loads((directory / manifest_name).read_text()).get("files", {})
    except (OSError, ValueError, AttributeError):
        return f"unreadable {manifest_name}"
    for name, digest in listed.items():
        file = directory / name
        if not file.exists() or io.sha256(file.read_bytes()) != digest:
            return f"{name} differs from {manifest_name}"
    return ""


def unloadable_policy(directory: Path) -> str:
    """Why a finished training's policy file cannot be used ("" if it loads); older train
    manifests record no sha256 of it, so it is loaded."""
    from gnc_meta.guidance.networks import load_policy

    try:
        load_policy(directory / layout.POLICY_FILE)
    except UserError:
        return f"unreadable {layout.POLICY_FILE}"
    return ""


def training_state(step: Step, results_dir: Path) -> tuple[str, str, dict | None]:
    """("done" | "resume" | "redo" | "run", reason, checkpoint) for a training step."""
    from gnc_meta.learning.train import (
        CHECKPOINT_FILE,
        CheckpointError,
        load_checkpoint,
        run_differences,
        run_identity,
        same_run,
    )

    spec, pid = _spec_and_policy(step)
    path = layout.seed_dir(results_dir, spec.name, pid.name, step.seed) / CHECKPOINT_FILE
    if not path.exists():
        return "run", "not trained", None
    try:
        saved = load_checkpoint(path)
    except CheckpointError:
        return "redo", "unreadable checkpoint", None
    identity = run_identity(spec, pid, train_config(step), step.seed)
    if saved["finished"] and same_run(saved["identity"], identity, ignore_budget=False):
        damaged = damaged_file(path.parent, layout.TRAIN_MANIFEST_FILE) or unloadable_policy(path.parent)
        if damaged:
            return "redo", damaged, saved
        return "done", f"trained ({saved['update']} updates)", saved
    if not saved["finished"] and same_run(saved["identity"], identity, ignore_budget=False):
        return "resume", f"checkpoint at update {saved['update']}", saved
    return "redo", f"trained with another configuration ({'; '.join(run_differences(saved['identity'], identity))})", saved


def _check_train(step: Step, results_dir: Path) -> tuple[str, str]:
    state, reason, _ = training_state(step, results_dir)
    return state, reason


def _check_evaluate(step: Step, results_dir: Path) -> tuple[str, str]:
    from gnc_meta.sim.spec import upgrade_spec_json

    spec, pid = _spec_and_policy(step)
    row = layout.seed_dir(results_dir, spec.name, pid.name, step.seed)
    if not (row / layout.SUMMARY_FILE).exists() or not (row / layout.MANIFEST_FILE).exists():
        return "run", "not evaluated"
    damaged = damaged_file(row, layout.MANIFEST_FILE)
    if damaged:
        return "redo", damaged
    saved = json.loads((row / layout.MANIFEST_FILE).read_text())
    if saved.get("episodes") != step.test_episodes or saved.get("seed") != TEST_SEED:
        return "redo", f"tested on {saved.get('episodes')} episodes, seed {saved.get('seed')}"
    if upgrade_spec_json(saved.get("sim", {})) != upgrade_spec_json(io.to_jsonable(spec.sim)):
        return "redo", "tested on another simulator configuration"
    if pid.learned:
        policy = row / layout.POLICY_FILE
        tested = saved.get("policy_file", {}).get("sha256")
        if not policy.exists() or tested != io.sha256(policy.read_bytes()):
            return "redo", "tested another policy file"
    else:
        from gnc_meta.controllers import load_controller

        try:
            current = io.to_jsonable(load_controller(spec, pid, results_dir).config)
        except UserError:
            return "run", "DR/DV not tuned"
        if saved.get("controller") != current:
            return "redo", "tested another controller configuration"
    return "done", "evaluated"


def _check_tune(step: Step, results_dir: Path) -> tuple[str, str]:
    if layout.tuning_path(results_dir, step.experiment).exists():
        return "done", "tuned"
    return "run", "not tuned"


def _check_table(step: Step, results_dir: Path) -> tuple[str, str]:
    from gnc_meta.reporting import tables

    path = layout.table_path(results_dir, step.experiment, layout.TABLE_MANIFEST_FILE)
    if not path.exists():
        return "run", "no table"
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        return "redo", "unreadable table manifest"
    current = {key: io.sha256(summary.read_bytes())
               for key, summary in tables.table_sources(results_dir, step.experiment).items()}
    if {k: v.get("sha256") for k, v in saved.get("rows", {}).items()} != current:
        return "redo", "rows changed since the table was written"
    for name, digest in saved.get("files", {}).items():
        file = layout.table_path(results_dir, step.experiment, name)
        if not file.exists() or io.sha256(file.read_bytes()) != digest:
            return "redo", f"{name} differs from its manifest"
    return "done", "up to date"


def _check_verify(step: Step, results_dir: Path) -> tuple[str, str]:
    return "run", "re-evaluate and compare with the summary on disk"


CHECKS: dict[str, Callable[[Step, Path], tuple[str, str]]] = {
    "train": _check_train, "evaluate": _check_evaluate, "verify": _check_verify, "tune": _check_tune,
    "table": _check_table}


# ----- what a step should cost -------------------------------------------------

def _training_costs(results_dir: Path) -> dict[tuple[str, str], float]:
    """Seconds per training episode of every committed training, by (experiment, policy)."""
    costs: dict[tuple[str, str], list[float]] = {}
    for path in results_dir.rglob(layout.TRAIN_MANIFEST_FILE):
        try:
            saved = json.loads(path.read_text())
            wall = saved.get("timing", {}).get("wall_s", saved.get("wall_s"))
            per_episode = float(wall) / float(saved["episodes"])
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
            continue
        costs.setdefault((saved.get("experiment", ""), saved.get("policy", "")), []).append(per_episode)
    return {key: statistics.median(values) for key, values in costs.items()}


def _estimate(step: Step, state: str, results_dir: Path, costs: dict[tuple[str, str], float]) -> float:
    """Estimated CPU seconds: from this row's own committed training if there is one, else
    the median of the same policy's trainings in other experiments, else a default."""
    if step.kind == "table":
        return TABLE_S
    if step.kind == "tune":
        return TUNE_S
    if step.kind in ("evaluate", "verify"):
        for seed in (step.seed, 0):  # this seed's last evaluation, else seed 0's
            manifest = layout.seed_dir(results_dir, step.experiment, step.policy, seed) / layout.MANIFEST_FILE
            try:
                saved = json.loads(manifest.read_text())
                return float(saved["timing"]["wall_s"]) * step.test_episodes / float(saved["episodes"])
            except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
                continue
        return DEFAULT_EVALUATE_S * step.test_episodes / TEST_EPISODES
    own = costs.get((step.experiment, step.policy))
    same_policy = [c for (_, policy), c in costs.items() if policy == step.policy]
    per_episode = own or (statistics.median(same_policy) if same_policy else DEFAULT_TRAIN_S_PER_EPISODE)
    episodes = step.train_episodes or experiments.get_variant(step.experiment).train_episodes
    if state == "resume":  # only the updates after the checkpoint are left
        _, _, saved = training_state(step, results_dir)
        episodes *= max(0.0, 1.0 - saved["update"] / train_config(step).updates)
    return per_episode * episodes


def format_duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
