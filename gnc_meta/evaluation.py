"""Batched test evaluation: N episodes as one batch -> per-episode results + summary.

Every controller is driven through the same interface (gnc_meta.guidance.base),
and the initial conditions depend only on the seed, so every policy evaluated
with the same seed meets exactly the same episodes.

The batch draws every initial condition at once from one generator, so splitting it
into chunks would change the episodes; instead the memory a batch needs is checked up
front, and a batch that does not fit is refused with the largest one that would.
"""

from __future__ import annotations

import gzip
import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch

from gnc_meta.common import io
from gnc_meta.common.errors import UserError
from gnc_meta.common.layout import (
    EPISODES_FILE,
    MANIFEST_FILE,
    SUMMARY_FILE,
    TOUCHDOWN_HEIGHT,
)
from gnc_meta.guidance.base import Controller
from gnc_meta.sim import state as sim_state
from gnc_meta.sim.casters import height_above_surface
from gnc_meta.sim.lander import OUTCOME_NAMES, LanderSim
from gnc_meta.sim.reward import TERM_NAMES
from gnc_meta.sim.spec import LanderSpec
from gnc_meta.sim.spec import (  # noqa: F401  (here too: where evaluation's callers look)
    BASE_BYTES_PER_EPISODE, PATH_BYTES_PER_STEP, TooManyEpisodes, bytes_per_episode, check_memory)

class NonFiniteAction(UserError, ArithmeticError):
    pass


def checked_action(controller: Controller, action: torch.Tensor) -> torch.Tensor:
    """A controller's action, refused if any value is NaN or infinite (NaN weights, say):
    the simulator would carry the NaN to the end of the episode without an error."""
    if not bool(torch.isfinite(action).all()):
        raise NonFiniteAction(f"the {controller.name} controller commanded a NaN or infinite thrust; its "
                              "policy file holds non-finite weights or scaler values: retrain it with gnc-meta train")
    return action


TEST_NOISE_SEED_OFFSET = 1_000_003
"""The exploration noise of a test with noise is seeded with the test seed plus this (training's
action noise takes the same offset from its seed), apart from the episodes' own draws."""


class NoTestNoise(UserError, ValueError):
    pass


def with_test_noise(controller: Controller, seed: int) -> Controller:
    """`controller` acting with its trained exploration noise on the test episodes of `seed`;
    only a learned policy has one (DR/DV and outside agents are refused)."""
    noisy = getattr(controller, "with_test_noise", None)
    if noisy is None:
        raise NoTestNoise(f"{controller.name} has no exploration noise to test with; --test-noise applies to "
                          "gnc-meta's learned policies (mlp, gru<T>)")
    return noisy(seed + TEST_NOISE_SEED_OFFSET)


NAVIGATION_COLUMNS = ("nav_position_error_f_m", "nav_velocity_error_f_mps",
                      "nav_position_error_rms_m", "nav_velocity_error_rms_mps")
"""Per-episode navigation error of a controller with its own estimate (drdv-pf): |r_hat - r| and
|v_hat - v| at the last navigation step before the episode ended, and their RMS over the steps."""


class NavigationErrors:
    """Running sums of a controller's navigation error per episode, at every navigation step."""

    def __init__(self, episodes: int):
        self.last = torch.full((episodes, 2), float("nan"), dtype=torch.float64)
        self.squares = torch.zeros(episodes, 2, dtype=torch.float64)
        self.count = torch.zeros(episodes, dtype=torch.float64)

    def add(self, sim: LanderSim, r_hat: torch.Tensor, v_hat: torch.Tensor) -> None:
        """The estimate (r_hat, v_hat) (N, 3) of the running rows, before the step."""
        truth, ids = sim.rows.state, sim.rows.episode
        errors = torch.stack([(r_hat - truth.r).norm(dim=-1), (v_hat - truth.v).norm(dim=-1)], dim=-1)
        self.last[ids] = errors
        self.squares[ids] += errors * errors
        self.count[ids] += 1

    def columns(self) -> dict[str, np.ndarray]:
        rms = (self.squares / self.count.clamp_min(1)[:, None]).sqrt()
        values = (self.last[:, 0], self.last[:, 1], rms[:, 0], rms[:, 1])
        return {name: value.numpy() for name, value in zip(NAVIGATION_COLUMNS, values)}


@dataclass
class Evaluation:
    episodes: pd.DataFrame  # one row per episode
    summary: dict
    wall_s: float
    env_steps: int


def run_episodes(spec: LanderSpec, controller: Controller, episodes: int, seed: int,
                 on_step: Callable[[int], None] | None = None,
                 log_terms: bool = False) -> tuple[pd.DataFrame, int]:
    """Run `episodes` test episodes as one batch; returns (per-episode table, env steps).
    The table's draw columns are the spec's `gnc_meta.sim.state.draws`; `log_terms` adds
    each reward term's sum over the episode (reward_tracking, ...; not in saved results).

    `on_step(finished)` is called after every navigation step with the number of
    episodes that finished in it (for a progress bar)."""
    check_memory(spec, episodes)
    generator = torch.Generator().manual_seed(seed)
    sim = LanderSim(spec, episodes, generator)
    start = sim.rows.params  # the draws (gnc_meta.sim.state): never changed by `step`
    final = {key: torch.full((episodes, 3), float("nan"), dtype=torch.float64) for key in ("r_f", "v_f")}
    scalars = {k: torch.full((episodes,), float("nan"), dtype=torch.float64)
               for k in ("fuel_kg", "glideslope_deg", "time_s")}
    terms = {name: torch.zeros(episodes, dtype=torch.float64) for name in TERM_NAMES} if log_terms else {}
    outcome = torch.zeros(episodes, dtype=torch.int64)
    success = torch.zeros(episodes, dtype=torch.bool)
    steps = 0
    state = controller.initial_state(episodes)
    # A controller with its own navigation (drdv-pf) has its estimate compared with the truth.
    navigation = NavigationErrors(episodes) if hasattr(controller, "navigation_estimate") else None
    with torch.no_grad():
        while len(sim):
            action, state = controller.act(sim.observe(), state)
            if navigation is not None:
                navigation.add(sim, *controller.navigation_estimate(state))
            out = sim.step(checked_action(controller, action))
            steps += len(sim)
            for name, value in out.terms.as_tensors().items() if log_terms else ():
                terms[name][sim.rows.episode] += value
            done = out.done
            if bool(done.any()):
                stats = sim.terminal_stats(done)
                ids = stats.episode
                final["r_f"][ids], final["v_f"][ids] = stats.r, stats.v
                for key in scalars:
                    scalars[key][ids] = getattr(stats, key)
                outcome[ids] = out.outcome[done]
                success[ids] = out.success[done]
                sim.remove(done)
                state = controller.keep(state, ~done)
            if on_step is not None:
                on_step(int(done.sum()))
    # Columns: per-axis draws, terminal r and v, their norms, scalar draws, terminal scalars.
    draws = sim_state.draws(spec)
    table = {"episode": np.arange(episodes)}
    per_axis = [(sim_state.columns(f), getattr(start, f.name)) for f in draws if f.metadata["shape"]]
    per_axis += [([f"{key}_{axis}" for axis in "xyz"], value) for key, value in final.items()]
    for names, value in per_axis:
        arr = value.numpy()
        for i, name in enumerate(names):
            table[name] = arr[:, i]
    table["r_f_norm_m"] = final["r_f"].norm(dim=-1).numpy()
    heights = height_above_surface(spec.observation, final["r_f"])  # exp6: above the shape model
    if heights is not None:
        table[TOUCHDOWN_HEIGHT] = heights.numpy()
    table["v_f_norm_mps"] = final["v_f"].norm(dim=-1).numpy()
    for f in draws:
        if not f.metadata["shape"]:
            table[sim_state.columns(f)[0]] = getattr(start, f.name).numpy()
    for key, value in scalars.items():
        table[key] = value.numpy()
    for name, value in terms.items():
        table[f"reward_{name}"] = value.numpy()
    if navigation is not None:
        table.update(navigation.columns())
    table["outcome"] = [OUTCOME_NAMES[int(o)] for o in outcome]
    table["success"] = success.numpy()
    return pd.DataFrame(table), steps


def stat(values: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "sigma": float(np.std(values, ddof=1)) if len(values) > 1 else 0.0,
            "max": float(np.max(values)), "min": float(np.min(values))}


def summarize(df: pd.DataFrame) -> dict:
    """mean / sigma / max / min of |r_f|, |v_f|, fuel, glideslope, time; rates of each outcome."""
    outcomes = df["outcome"].value_counts().to_dict()
    return {
        "episodes": int(len(df)),
        "position_m": stat(df["r_f_norm_m"].to_numpy()),
        "velocity_mps": stat(df["v_f_norm_mps"].to_numpy()),
        "fuel_kg": stat(df["fuel_kg"].to_numpy()),
        "glideslope_deg": stat(df["glideslope_deg"].to_numpy()),
        "time_s": stat(df["time_s"].to_numpy()),
        **({TOUCHDOWN_HEIGHT: stat(df[TOUCHDOWN_HEIGHT].dropna().to_numpy())}
           if TOUCHDOWN_HEIGHT in df and df[TOUCHDOWN_HEIGHT].notna().any() else {}),
        "success_rate": float(df["success"].mean()),
        "outcomes": {name: int(outcomes.get(name, 0)) for name in OUTCOME_NAMES.values() if name != "running"},
        **({"navigation": {name: stat(df[name].to_numpy()) for name in NAVIGATION_COLUMNS}}
           if NAVIGATION_COLUMNS[0] in df else {}),
    }


def evaluate(spec: LanderSpec, controller: Controller, episodes: int, seed: int,
             on_step: Callable[[int], None] | None = None) -> Evaluation:
    t0 = time.perf_counter()
    df, steps = run_episodes(spec, controller, episodes, seed, on_step)
    wall = time.perf_counter() - t0
    return Evaluation(df, summarize(df), wall, steps)


def save(result: Evaluation, out_dir: Path, config: dict, locked: bool = False) -> None:
    """Write episodes, summary and manifest under `out_dir` as one set (io.write_set: the
    summary, which marks a row as evaluated, goes last), holding the directory's lock
    (`locked`: the caller holds it already, for the whole evaluation)."""
    io.ensure_dir(out_dir)
    # gzip.compress stores no file name or time, so the same episodes give the same bytes.
    csv_text = io.csv_text(result.episodes, float_format="%.6g")
    episodes_gz = gzip.compress(csv_text.encode(), mtime=0)
    summary_text = io.json_text(result.summary).encode()
    timing = {
        "wall_s": round(result.wall_s, 3),
        "episodes_per_s": round(result.summary["episodes"] / result.wall_s, 1),
        "env_steps": result.env_steps,
        "env_steps_per_s": round(result.env_steps / result.wall_s, 1),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    manifest = io.manifest("evaluate", config, timing, {EPISODES_FILE: episodes_gz, SUMMARY_FILE: summary_text})
    files = {EPISODES_FILE: episodes_gz, MANIFEST_FILE: io.json_text(manifest).encode(), SUMMARY_FILE: summary_text}
    if locked:
        io.write_set(out_dir, files, marker=SUMMARY_FILE)
        return
    with io.dir_lock(out_dir):
        io.write_set(out_dir, files, marker=SUMMARY_FILE)


def trajectories(spec: LanderSpec, controller: Controller, episodes: int | list[int], seed: int,
                 of: int | None = None, observations: bool = False) -> pd.DataFrame:
    """States of some test episodes at every navigation step (for plots): one row per
    (episode, step) with t, r, v, mass and the thrust of the step that led there (NaN at the
    start). The episodes are those that `run_episodes(spec, controller, of, seed)` runs (the
    draws of a batch depend on its size), and `episodes` picks them: a count (the first ones) or
    a list of indices; `of` defaults to just enough. Only the picked episodes are simulated.
    `observations`: also the observation the policy was given at that state, obs_0 ... (NaN at
    an episode's end, where none is made: observing again would draw the sensor's noise again)."""
    ids = list(range(episodes)) if isinstance(episodes, int) else sorted(set(episodes))
    total = of or max(ids) + 1
    if not ids or ids[0] < 0 or ids[-1] >= total:
        raise ValueError(f"episode indices must be in [0, {total}), got {ids[:3]}...")
    check_memory(spec, total)  # the draws of all `total` episodes are made, then most dropped
    generator = torch.Generator().manual_seed(seed)
    sim = LanderSim(spec, total, generator)
    keep = torch.zeros(total, dtype=torch.bool)
    keep[ids] = True
    sim.remove(~keep)
    state = controller.initial_state(len(ids))
    frames = []

    def record(thrust):
        rows = sim.rows.state
        data = {"episode": sim.rows.episode.numpy(), "t_s": rows.t.numpy(), "mass_kg": rows.m.numpy()}
        for i, axis in enumerate("xyz"):
            data[f"r_{axis}"] = rows.r[:, i].numpy()
            data[f"v_{axis}"] = rows.v[:, i].numpy()
            data[f"thrust_{axis}"] = thrust[:, i].numpy()
        frames.append(pd.DataFrame(data))

    with torch.no_grad():
        record(torch.full((len(ids), 3), float("nan"), dtype=torch.float64))
        alive = np.ones(len(ids), dtype=bool)  # the last frame's rows still in the simulator, in its order
        while len(sim):
            obs = sim.observe()
            if observations:  # the observation belongs to the state recorded last
                values = np.full((alive.size, obs.vector.shape[1]), np.nan)
                values[alive] = obs.vector.numpy()
                frames[-1] = frames[-1].join(pd.DataFrame(values, columns=[f"obs_{j}" for j in range(values.shape[1])]))
            action, state = controller.act(obs, state)
            out = sim.step(checked_action(controller, action))
            record(out.thrust)
            alive = ~out.done.numpy()
            sim.remove(out.done)
            state = controller.keep(state, ~out.done)
    return pd.concat(frames, ignore_index=True).sort_values(["episode", "t_s"], kind="stable")
