"""The stages of a table row as plain functions: train, evaluate, tune DR/DV, write the
tables. Each writes its results and one manifest beside them, all in the format of
`io.manifest` (stage, configuration, code version, environment, timing, file hashes).
The CLI, scripts/ablate.py and the tests call these; none of them prints.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from gnc_meta import evaluation
from gnc_meta.common import io, layout
from gnc_meta.experiments import ExperimentSpec
from gnc_meta.guidance.base import Controller
from gnc_meta.guidance.catalog import PolicyId


def check_before_work(spec: ExperimentSpec, test_episodes: int) -> None:
    """Refuse, before a command makes any directory or starts any work, a test batch that cannot
    fit in memory and a missing, corrupt or changed terrain or shape model."""
    from gnc_meta.world.shapes import check_surfaces

    evaluation.check_memory(spec.sim, test_episodes)
    check_surfaces(spec)


def train_row(spec: ExperimentSpec, policy: PolicyId, seed: int, results_dir: Path, episodes: int | None = None,
              resume: bool = False, restart: bool = False, on_update: Callable[[dict], None] | None = None,
              **overrides):
    """Train one seed of a learned row (`overrides`: TrainConfig fields, for ablations); the
    policy, checkpoint, learning curve and train_manifest.json go to its seed directory."""
    from gnc_meta.learning.train import config_for, train  # torch-heavy
    from gnc_meta.world.shapes import check_surfaces

    check_surfaces(spec)  # a bad shape model is refused before a results directory is made
    cfg = config_for(policy, episodes, spec, **overrides)
    return train(spec, policy, cfg, seed, results_dir, resume=resume, restart=restart, on_update=on_update)


def evaluate_row(spec: ExperimentSpec, policy: PolicyId, episodes: int, seed: int, results_dir: Path,
                 controller: Controller | None = None, train_seed: int = 0,
                 on_step: Callable[[int], None] | None = None, extra: dict | None = None,
                 test_noise: bool = False) -> evaluation.Evaluation:
    """Test one trained seed of a row (`seed`: the test episodes; `train_seed`: which policy)
    and write episodes.csv.gz, summary.json and manifest.json to its seed directory; with
    `test_noise`, act with the policy's exploration noise (evaluation.TEST_NOISE_SEED_OFFSET)
    and write them to its test-noise/ directory (layout.test_dir)."""
    out_dir = io.ensure_dir(layout.test_dir(results_dir, spec.name, policy.name, train_seed, test_noise))
    with io.dir_lock(out_dir):  # held from the start: a second command on the row is refused at once
        return _evaluate_row(spec, policy, episodes, seed, results_dir, controller, train_seed, on_step, extra,
                             test_noise, out_dir)


def _evaluate_row(spec, policy, episodes, seed, results_dir, controller, train_seed, on_step, extra, test_noise,
                  out_dir) -> evaluation.Evaluation:
    from gnc_meta.controllers import load_controller, policy_path

    controller = controller or load_controller(spec, policy, results_dir, train_seed)
    if test_noise:
        controller = evaluation.with_test_noise(controller, seed)
    result = evaluation.evaluate(spec.sim, controller, episodes, seed, on_step=on_step)
    if test_noise:  # a deterministic summary stays as it always was: no key means deterministic
        result.summary["test_mode"] = "noise"
    config = {"experiment": spec.name, "policy": policy.name, "episodes": episodes, "seed": seed, **(extra or {}),
              "test_mode": "noise" if test_noise else "deterministic",
              "sim": io.to_jsonable(spec.sim), "controller": io.to_jsonable(getattr(controller, "config", None))}
    if policy.learned:
        path = policy_path(results_dir, spec.name, policy, train_seed)
        config["train_seed"] = train_seed
        config["policy_file"] = {"path": str(path), "sha256": io.sha256(path.read_bytes())}
    elif getattr(controller, "source", None):  # an external agent (gnc_meta.guidance.external)
        config["policy_file"] = controller.source
    evaluation.save(result, out_dir, config, locked=True)
    return result


def tune_drdv(spec: ExperimentSpec, episodes: int, low: float, high: float, results_dir: Path,
              on_value: Callable[[float, dict], None] | None = None) -> tuple[dict, Path]:
    """Tune DR/DV's nominal gravity (gnc_meta.tuning) and write tuning.json, which is both
    the result (best_gravity_mps2, read by `evaluate`) and its manifest."""
    from gnc_meta import tuning

    start = time.perf_counter()
    record = tuning.tune(spec, episodes, low, high, on_value=on_value)
    path = layout.tuning_path(results_dir, spec.name)
    io.write_json(path, io.manifest("tune-drdv", record, {"wall_s": round(time.perf_counter() - start, 3)}, {}))
    return record, path


def write_tables(spec: ExperimentSpec, results_dir: Path) -> list[Path]:
    """Write table.csv and table.tex from the rows' saved summaries, with table_manifest.json
    naming the summary (by sha256) that each row came from, as one set."""
    from gnc_meta.reporting import tables

    built = tables.build(spec, results_dir)
    files = {layout.TABLE_CSV_FILE: tables.to_csv_text(built).encode(),
             layout.TABLE_TEX_FILE: tables.to_latex(spec, built).encode()}
    sources = {key: {"path": str(summary), "sha256": io.sha256(summary.read_bytes())}
               for key, summary in tables.table_sources(results_dir, spec.name).items()}
    manifest = io.manifest("table", {"experiment": spec.name, "rows": sources}, {}, files)
    out = io.ensure_dir(layout.experiment_dir(results_dir, spec.name))
    with io.dir_lock(out):
        io.write_set(out, {**files, layout.TABLE_MANIFEST_FILE: io.json_text(manifest).encode()},
                     marker=layout.TABLE_MANIFEST_FILE)
    return [out / name for name in files]


def write_seed_spread(spec: ExperimentSpec, results_dir: Path) -> Path | None:
    """Write table_seeds.csv (each paper cell over the training seeds, tables.seed_spread)
    when some learned row is evaluated; None when none is."""
    from gnc_meta.reporting import tables

    spread = tables.seed_spread(spec, results_dir)
    return None if spread.empty else tables.write_seed_spread(spec, spread, results_dir)
