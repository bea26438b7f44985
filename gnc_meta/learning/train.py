"""Training loop: rollouts, PPO updates, learning curve, atomic checkpoints, resume.

Files under results/<experiment>/<policy>/:
  checkpoint.pt       everything needed to resume (weights, optimisers, scaler,
                      servo, RNG states, update count, learning curve), always a
                      state between whole updates: written every `checkpoint_every`
                      updates, at least every CHECKPOINT_INTERVAL_S, on Ctrl-C / SIGTERM
                      (after the update in progress) and at the end
  policy.pt           the trained policy alone (what `evaluate` loads)
  learning_curve.csv  one row per update
  train_manifest.json configuration, seed, code version, timings
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import pandas as pd
import torch

from gnc_meta.common import io, layout
from gnc_meta.common.errors import UserError
from gnc_meta.common.layout import (
    CHECKPOINT_FILE,
    CURVE_FILE,
    POLICY_FILE,
    TRAIN_MANIFEST_FILE,
)
from gnc_meta.experiments import ExperimentSpec
from gnc_meta.guidance.catalog import PolicyId
from gnc_meta.guidance.contract import PolicyContract, observation_record
from gnc_meta.guidance.networks import load_tensors, save_policy, save_tensors
from gnc_meta.learning import LEGACY_TRAIN, compiled
from gnc_meta.learning.ppo import PPO, TrainConfig, collect, lander_factory
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.spec import upgrade_spec_json

CURVE_COLUMNS = ("update", "episodes", "r_mean", "r_sigma", "r_max", "v_mean", "v_sigma", "v_max")  # in every curve
CHECKPOINT_INTERVAL_S = 60.0  # at most this long between checkpoints: what a kill can lose


class CheckpointError(UserError):
    pass


def config_for(policy: PolicyId, episodes: int | None, spec: ExperimentSpec, **overrides) -> TrainConfig:
    """The TrainConfig of a policy name: mlp -> no GRU; gruT -> GRU unrolled T steps; the
    critic as the experiment says (ExperimentSpec.critic_input, critic_recurrent)."""
    if not policy.learned:
        raise UserError("DR/DV is not trained; use gnc-meta evaluate --policy drdv")
    fields = {"episodes": episodes or spec.train_episodes, "recurrent": policy.kind == "gru",
              "unroll_steps": policy.steps or 1, "critic_input": spec.critic_input,
              "critic_recurrent": spec.critic_recurrent, "trim_chunks": spec.trim_chunks}
    return TrainConfig(**(fields | overrides))


def run_identity(spec: ExperimentSpec, policy: PolicyId, cfg: TrainConfig, seed: int) -> dict:
    """What must match for a checkpoint to belong to this training run."""
    return {"experiment": spec.name, "policy": policy.name, "seed": seed,
            "train": io.to_jsonable(cfg), "sim": io.to_jsonable(spec.training_sim)}


@dataclass
class TrainResult:
    out_dir: Path
    updates: int
    episodes: int
    wall_s: float
    skipped: bool  # a finished checkpoint of the same configuration already existed
    curve: pd.DataFrame


def _saved_count(results_dir: Path, spec: ExperimentSpec, policy: PolicyId, seed: int, read) -> int | None:
    """read(checkpoint) as an int, for the checkpoint of this row and seed; None without a readable one."""
    path = layout.seed_dir(results_dir, spec.name, policy.name, seed) / CHECKPOINT_FILE
    try:
        return int(read(load_checkpoint(path)))
    except (CheckpointError, KeyError, TypeError, ValueError):
        return None


def started_update(results_dir: Path, spec: ExperimentSpec, policy: PolicyId, seed: int) -> int | None:
    """The update the checkpoint of this row and seed holds; None without a readable one."""
    return _saved_count(results_dir, spec, policy, seed, lambda state: state["update"])


def started_budget(results_dir: Path, spec: ExperimentSpec, policy: PolicyId, seed: int) -> int | None:
    """The training budget (episodes) that the checkpoint of this row and seed was started
    with: what a resume without --episodes continues to. None without a readable checkpoint."""
    return _saved_count(results_dir, spec, policy, seed, lambda state: state["identity"]["train"]["episodes"])


def load_checkpoint(path: Path) -> dict:
    """Read a checkpoint.pt: tensors and plain containers only (`load_tensors`), so that no
    file in a results directory can run code when a command opens it."""
    try:
        state = load_tensors(path)
        if not isinstance(state, dict) or state.get("format") != "gnc-meta-checkpoint-1":
            raise ValueError("not a gnc-meta checkpoint")
        return state
    except Exception as exc:
        raise CheckpointError(f"cannot read checkpoint {path} ({exc}); delete it or pass --restart") from None


BOOKKEEPING = ("checkpoint_every",)  # TrainConfig fields that do not change the result
RECURRENT_ONLY = ("gru_init",)  # TrainConfig fields that do not change a training without any GRU


def _core_identity(ident: dict, ignore_budget: bool) -> dict:
    """The parts of a run identity that decide the result, with fields added since it was
    written filled in as it was trained."""
    train_cfg = {**io.to_jsonable(TrainConfig()), **LEGACY_TRAIN, **ident["train"]}
    ignored = BOOKKEEPING + (("episodes",) if ignore_budget else ())
    critic_gru = train_cfg["recurrent"] if train_cfg["critic_recurrent"] is None else train_cfg["critic_recurrent"]
    ignored += RECURRENT_ONLY if not (train_cfg["recurrent"] or critic_gru) else ()
    return {**ident, "train": {k: v for k, v in train_cfg.items() if k not in ignored},
            "sim": upgrade_spec_json(ident["sim"])}


def same_run(saved: dict, identity: dict, ignore_budget: bool) -> bool:
    return _core_identity(saved, ignore_budget) == _core_identity(identity, ignore_budget)


def run_differences(saved: dict, identity: dict) -> list[str]:
    """What differs between two run identities, for messages: "field: old -> new" for each
    training field, the key's name for anything else (sim, seed, ...)."""
    a, b = _core_identity(saved, False), _core_identity(identity, False)
    # A GRU-only field that one side ignores (it had no GRU) is not what changed.
    fields = (set(a["train"]) & set(b["train"])) | (set(a["train"]) ^ set(b["train"])) - set(RECURRENT_ONLY)
    out = [f"{k}: {a['train'].get(k)} -> {b['train'].get(k)}"
           for k in sorted(fields) if a["train"].get(k) != b["train"].get(k)]
    return out + [k for k in sorted(set(a) | set(b)) if k != "train" and a.get(k) != b.get(k)]


def _nothing_to_resume(ckpt_path: Path) -> CheckpointError:
    return CheckpointError(f"nothing to resume: no checkpoint at {ckpt_path}; run without --resume")


def check_resume_restart(resume: bool, restart: bool) -> None:
    if resume and restart:
        raise UserError("--resume continues the last checkpoint and --restart discards it; pass only one of them")


@contextlib.contextmanager
def _stop_between_updates() -> Iterator[list[int]]:
    """Note Ctrl-C (SIGINT) and SIGTERM instead of raising them, so that training stops at
    the end of the current update and its checkpoint never holds half an update. A second
    Ctrl-C stops at once (the last checkpoint stays as it was). Signals can only be caught
    on the main thread; elsewhere this does nothing."""
    requested: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield requested
        return

    def note(signum, frame):
        requested.append(signum)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, note)
    try:
        yield requested
    finally:
        for sig, handler in previous.items():
            if handler is not None:  # None: a handler not set from Python, nothing to restore
                signal.signal(sig, handler)


def concurrent_update() -> bool:
    """Whether PPO.update should run its value epochs in a second thread: when the process may
    use two cores. The result is bit-identical either way; the update was 1.4x faster here with
    both cores already busy with other trainings (benchmarks/bench_training.py prints it)."""
    try:
        return len(os.sched_getaffinity(0)) >= 2
    except AttributeError:  # no sched_getaffinity (macOS)
        return (os.cpu_count() or 1) >= 2


def train(spec: ExperimentSpec, policy: PolicyId, cfg: TrainConfig, seed: int, results_dir: Path,
          resume: bool = False, restart: bool = False,
          on_update: Callable[[dict], None] | None = None) -> TrainResult:
    """Train (or resume, or skip a finished identical training), holding the lock of the
    policy's results directory throughout."""
    check_resume_restart(resume, restart)
    out_dir = layout.seed_dir(results_dir, spec.name, policy.name, seed)
    ckpt_path = out_dir / CHECKPOINT_FILE
    if resume and not ckpt_path.exists():  # checked before any directory is made
        raise _nothing_to_resume(ckpt_path)
    io.ensure_dir(out_dir)
    threads = torch.get_num_threads()  # a resume may pin the training's own count: restored after
    try:
        with io.dir_lock(out_dir):
            return _train(spec, policy, cfg, seed, out_dir, resume, restart, on_update)
    finally:
        torch.set_num_threads(threads)


def pin_threads(recorded: int | None) -> None:
    """Resume with the thread count the training ran with (`recorded`, from its checkpoint): on
    some CPUs the matrix products' last bits depend on it, and a resume must give the
    uninterrupted run bit for bit. Says so when that overrides the caller's count."""
    if recorded is None or recorded == torch.get_num_threads():
        return
    warnings.warn(f"resuming with {recorded} torch thread(s), as this training ran, not "
                  f"{torch.get_num_threads()}: on some CPUs the thread count changes the last bits of the "
                  "results, and a resumed training must equal an uninterrupted one", stacklevel=3)
    torch.set_num_threads(recorded)


def _train(spec: ExperimentSpec, policy: PolicyId, cfg: TrainConfig, seed: int, out_dir: Path,
           resume: bool, restart: bool, on_update: Callable[[dict], None] | None) -> TrainResult:
    ckpt_path = out_dir / CHECKPOINT_FILE
    identity = run_identity(spec, policy, cfg, seed)
    make_sim = lander_factory(spec.training_sim, privileged=cfg.privileged)
    obs_dim, act_dim = spec.training_sim.obs_dim, LanderSim.act_dim

    with torch.random.fork_rng():  # initial weights from the seed, global RNG left as it was
        torch.manual_seed(seed)
        ppo = PPO(obs_dim, act_dim, cfg)
    sim_gen = torch.Generator().manual_seed(seed)
    action_gen = torch.Generator().manual_seed(seed + 1_000_003)
    curve: list[dict] = []
    update, wall_before = 0, 0.0

    existing = load_checkpoint(ckpt_path) if ckpt_path.exists() and not restart else None
    if resume and existing is None:
        raise _nothing_to_resume(ckpt_path)
    if existing is not None:
        if existing["finished"] and same_run(existing["identity"], identity, ignore_budget=False):
            return TrainResult(out_dir, existing["update"], existing["update"] * cfg.episodes_per_update,
                               existing["wall_s"], True, pd.DataFrame(existing["curve"]))
        if not same_run(existing["identity"], identity, ignore_budget=resume):
            raise CheckpointError(
                f"checkpoint {ckpt_path} belongs to another configuration; pass --restart to overwrite it")
        if not resume:
            raise CheckpointError(
                f"an unfinished training exists at {ckpt_path} (update {existing['update']}); "
                "pass --resume to continue it or --restart to start over")
        if existing["update"] > cfg.updates:  # a resume may extend the budget, never undo updates
            done = existing["update"] * cfg.episodes_per_update
            raise CheckpointError(
                f"checkpoint {ckpt_path} has trained {done:,} episodes, more than --episodes {cfg.episodes:,}; "
                f"resume with --episodes {done:,} or more, or without --episodes (its own budget)")
        pin_threads(existing.get("threads"))  # checkpoints before the field: the caller's count
        ppo.load_state_dict(existing["ppo"])
        sim_gen.set_state(existing["sim_gen"])
        action_gen.set_state(existing["action_gen"])
        curve, update, wall_before = existing["curve"], existing["update"], existing["wall_s"]

    T = cfg.unroll_steps if cfg.recurrent else 1
    # Compiled or eager, chosen for this part of the training (gnc_meta.learning.compiled).
    step, rollout_mode = compiled.rollout_step(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update,
                                               cfg.updates - update)
    concurrent = concurrent_update()
    code = io.code_version()  # the code that trains, recorded before anything can change it
    t0 = time.perf_counter()
    last_save = time.monotonic()

    def save_checkpoint(finished: bool) -> None:
        nonlocal last_save
        wall = wall_before + time.perf_counter() - t0
        state = {"format": "gnc-meta-checkpoint-1", "identity": identity, "ppo": ppo.state_dict(),
                 "sim_gen": sim_gen.get_state(), "action_gen": action_gen.get_state(),
                 "update": update, "curve": curve, "wall_s": wall, "finished": finished,
                 "threads": torch.get_num_threads()}
        save_tensors(ckpt_path, state)
        frame = pd.DataFrame(curve)
        io.atomic_write(out_dir / CURVE_FILE, lambda p: frame.to_csv(p, index=False, float_format="%.6g"))
        last_save = time.monotonic()

    # Only a state between whole updates may be checkpointed: `whole` is False while an
    # update (or the warm-up) is half applied.
    whole = True
    with _stop_between_updates() as stop:
        try:
            if existing is None:
                # Warm-up: one rollout of the initial policy fills the observation scaler.
                # (A checkpoint at update 0 was saved after it: a resumed run skips it.)
                whole = False
                warm, raw = collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update, sim_gen, action_gen,
                                    T, step)
                ppo.update_scalers(warm, raw)
                whole = True
            while update < cfg.updates and not stop:
                whole = False
                t_update = time.perf_counter()
                rollout, raw = collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update,
                                       sim_gen, action_gen, T, step)
                ppo.update_scalers(rollout, raw)
                stats = ppo.update(rollout, concurrent=concurrent)
                update += 1
                r_f, v_f = rollout.stats.r_f, rollout.stats.v_f
                ret = (rollout.reward_shaping + rollout.reward_terminal).sum(0)
                row = {
                    "update": update, "episodes": update * cfg.episodes_per_update,
                    "r_mean": float(r_f.mean()), "r_sigma": float(r_f.std()), "r_max": float(r_f.max()),
                    "v_mean": float(v_f.mean()), "v_sigma": float(v_f.std()), "v_max": float(v_f.max()),
                    "success_rate": float(rollout.stats.success.float().mean()),
                    "return_mean": float(ret.mean()), "kl": stats.kl, "clip": stats.clip,
                    "lr_multiplier": stats.lr_multiplier, "policy_epochs": stats.policy_epochs,
                    "value_loss": stats.value_loss, "explained_variance": stats.explained_variance,
                    "policy_std": float((0.5 * ppo.policy.log_var.detach()).exp().mean()),
                    "env_steps": rollout.steps, "update_s": time.perf_counter() - t_update,
                }
                curve.append(row)
                whole = True
                if on_update is not None:
                    on_update(row)
                # Every checkpoint_every updates and at least every CHECKPOINT_INTERVAL_S, so
                # a kill loses at most about a minute; the last update saves below.
                due = (update % cfg.checkpoint_every == 0
                       or time.monotonic() - last_save >= CHECKPOINT_INTERVAL_S)
                if due and update < cfg.updates:
                    save_checkpoint(finished=False)
        except KeyboardInterrupt:  # a second Ctrl-C, or one raised by on_update
            if whole:
                save_checkpoint(finished=False)
            raise
        if update < cfg.updates:  # stopped by a signal, between two updates
            save_checkpoint(finished=False)
            raise KeyboardInterrupt

    # The finished set: the last state, then policy.pt and train_manifest.json, and only then
    # the checkpoint marked finished. A kill anywhere in between leaves an unfinished training
    # at its last update, which --resume completes (nothing to retrain) and evaluate refuses.
    save_checkpoint(finished=False)
    wall = wall_before + time.perf_counter() - t0
    save_policy(out_dir / POLICY_FILE, ppo.policy, ppo.scaler, policy, obs_dim, act_dim,
                extra={"experiment": spec.name, "seed": seed, "updates": update},
                contract=PolicyContract(policy.name, spec.name, observation_record(spec.training_sim), identity))
    frame = pd.DataFrame(curve)
    env_steps = int(frame["env_steps"].sum()) if len(frame) else 0
    manifest = io.manifest(
        "train", {**identity, "updates": update, "episodes": update * cfg.episodes_per_update,
                  "env_steps": env_steps, "threads": torch.get_num_threads(), "rollout": rollout_mode,
                  "concurrent_update": concurrent},
        {"wall_s": round(wall, 1), "env_steps_per_s": round(env_steps / max(wall, 1e-9), 1)},
        {name: (out_dir / name).read_bytes() for name in (POLICY_FILE, CURVE_FILE)})
    manifest["code"] = code  # the code that trained (a resumed training: its last part's, as for "rollout")
    io.write_json(out_dir / TRAIN_MANIFEST_FILE, manifest)
    save_checkpoint(finished=True)
    return TrainResult(out_dir, update, update * cfg.episodes_per_update, wall, False, frame)
