"""Tuning of DR/DV's nominal gravity for the asteroid (paper, 'Experiments': "we tuned the
nominal gravity parameter used in the time to go calculation ... the optimal setting ... is
quite a bit higher than the actual environmental gravity").

The search: a log-spaced grid of |g| values, then a finer log grid around the best, each
value scored on the same fixed tuning episodes (a seed different from the test seed, so the
test set is never tuned on). Score (lower is better): mean |r_f| / r_lim + mean |v_f| / v_lim,
the two landing limits of the experiment's reward. The result is saved to
results/<experiment>/drdv/tuning.json; `evaluate` then uses the tuned value.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable

import numpy as np

from gnc_meta import evaluation
from gnc_meta.common import io, layout
from gnc_meta.experiments import ExperimentSpec
from gnc_meta.guidance.drdv import DrdvController
from gnc_meta.guidance.drdv_config import DrdvConfig

TUNING_SEED = 20_191_293  # not the test seed (0)


def with_gravity(config: DrdvConfig, g: float) -> DrdvConfig:
    return dataclasses.replace(config, gravity_mps2=(0.0, 0.0, -float(g)))


def score(summary: dict, spec: ExperimentSpec) -> float:
    rew = spec.sim.reward
    return summary["position_m"]["mean"] / rew.r_lim_m + summary["velocity_mps"]["mean"] / rew.v_lim_mps


def tune(spec: ExperimentSpec, episodes: int = 1000, low: float = 1e-4, high: float = 0.1, points: int = 13,
         refine_points: int = 9, on_value: Callable[[float, dict], None] | None = None) -> dict:
    """Grid search over the nominal |g| used by DR/DV; returns the record that is saved."""
    if spec.drdv is None:
        raise ValueError(f"{spec.name} has no DR/DV baseline to tune")
    trials = []

    def trial(g):
        result = evaluation.evaluate(spec.sim, DrdvController(with_gravity(spec.drdv, g)), episodes, TUNING_SEED)
        entry = {"gravity_mps2": float(g), "score": score(result.summary, spec),
                 "position_mean_m": result.summary["position_m"]["mean"],
                 "velocity_mean_mps": result.summary["velocity_mps"]["mean"],
                 "success_rate": result.summary["success_rate"]}
        trials.append(entry)
        if on_value is not None:
            on_value(g, entry)
        return entry["score"]

    coarse = np.geomspace(low, high, points)
    scores = [trial(g) for g in coarse]
    i = int(np.argmin(scores))
    step = math.log(coarse[1] / coarse[0])
    fine = np.exp(np.linspace(math.log(coarse[i]) - step, math.log(coarse[i]) + step, refine_points))
    for g in fine:
        if not any(math.isclose(g, t["gravity_mps2"], rel_tol=1e-9) for t in trials):
            trial(g)
    best = min(trials, key=lambda t: t["score"])
    return {"experiment": spec.name, "episodes": episodes, "seed": TUNING_SEED,
            "score": "mean |r_f| / r_lim + mean |v_f| / v_lim (lower is better)",
            "best_gravity_mps2": best["gravity_mps2"], "best": best,
            "trials": sorted(trials, key=lambda t: t["gravity_mps2"])}


def tuned_config(spec: ExperimentSpec, results_dir: Path) -> DrdvConfig:
    """The experiment's DR/DV config with the saved tuned gravity, if there is one."""
    path = layout.tuning_path(results_dir, spec.name)
    if spec.drdv is None or not path.exists():
        return spec.drdv
    fix = f"delete it and tune again: gnc-meta tune-drdv {spec.name}{layout.dir_option(results_dir)}"
    record = io.read_json(path, fix)
    g = record.get("best_gravity_mps2") if isinstance(record, dict) else None
    if not isinstance(g, (int, float)) or not 0 < g < math.inf:
        raise io.BadResultFile(f"{path} holds no positive best_gravity_mps2; {fix}")
    return with_gravity(spec.drdv, g)
