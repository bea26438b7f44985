"""Training loop: rollouts, PPO updates, learning curve, atomic checkpoints, resume.

Files under results/<experiment>/<policy>/:
  checkpoint.pt       everything needed to resume (weights, optimisers, scaler,
                      servo, RNG states, update count, learning curve)
  policy.pt           the trained policy alone (what `evaluate` loads)
  learning_curve.csv  one row per update
  train_manifest.json configuration, seed, code version, timings
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pandas as pd
import torch

from gnc_meta import io, layout
from gnc_meta.errors import UserError
from gnc_meta.experiments import ExperimentSpec
from gnc_meta.guidance.catalog import PolicyId
from gnc_meta.guidance.loading import POLICY_FILE
from gnc_meta.guidance.contract import PolicyContract, observation_record
from gnc_meta.guidance.networks import save_policy
from gnc_meta.learning.ppo import PPO, TrainConfig, collect, lander_factory
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.spec import upgrade_spec_json

CHECKPOINT_FILE = "checkpoint.pt"
CURVE_FILE = "learning_curve.csv"
TRAIN_MANIFEST_FILE = "train_manifest.json"


class CheckpointError(UserError):
    pass


def config_for(policy: PolicyId, episodes: int | None, spec: ExperimentSpec, **overrides) -> TrainConfig:
    """The TrainConfig of a policy name: mlp -> no GRU; gruT -> GRU unrolled T steps."""
    if not policy.learned:
        raise UserError("DR/DV is not trained; use gnc-meta evaluate --policy drdv")
    fields = {"episodes": episodes or spec.train_episodes, "recurrent": policy.kind == "gru",
              "unroll_steps": policy.steps or 1}
    return TrainConfig(**(fields | overrides))


def _identity(spec: ExperimentSpec, policy: PolicyId, cfg: TrainConfig, seed: int) -> dict:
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


def load_checkpoint(path: Path) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(state, dict) or state.get("format") != "gnc-meta-checkpoint-1":
            raise ValueError("not a gnc-meta checkpoint")
        return state
    except Exception as exc:
        raise CheckpointError(f"cannot read checkpoint {path} ({exc}); delete it or pass --restart") from None


BOOKKEEPING = ("checkpoint_every",)  # TrainConfig fields that do not change the result


def _same_run(saved: dict, identity: dict, ignore_budget: bool) -> bool:
    ignored = BOOKKEEPING + (("episodes",) if ignore_budget else ())

    defaults = io.to_jsonable(TrainConfig())  # fields added since a checkpoint was written

    def core(ident: dict) -> dict:
        train_cfg = {**defaults, **ident["train"]}
        return {**ident, "train": {k: v for k, v in train_cfg.items() if k not in ignored},
                "sim": upgrade_spec_json(ident["sim"])}

    return core(saved) == core(identity)


def train(spec: ExperimentSpec, policy: PolicyId, cfg: TrainConfig, seed: int, results_dir: Path,
          resume: bool = False, restart: bool = False,
          on_update: Callable[[dict], None] | None = None) -> TrainResult:
    out_dir = io.ensure_dir(layout.seed_dir(results_dir, spec.name, policy.name, seed))
    ckpt_path = out_dir / CHECKPOINT_FILE
    identity = _identity(spec, policy, cfg, seed)
    make_sim = lander_factory(spec.training_sim)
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
        raise CheckpointError(f"nothing to resume: no checkpoint at {ckpt_path}; run without --resume")
    if existing is not None:
        if existing["finished"] and _same_run(existing["identity"], identity, ignore_budget=False):
            return TrainResult(out_dir, existing["update"], existing["update"] * cfg.episodes_per_update,
                               existing["wall_s"], True, pd.DataFrame(existing["curve"]))
        if not _same_run(existing["identity"], identity, ignore_budget=resume):
            raise CheckpointError(
                f"checkpoint {ckpt_path} belongs to another configuration; pass --restart to overwrite it")
        if not resume:
            raise CheckpointError(
                f"an unfinished training exists at {ckpt_path} (update {existing['update']}); "
                "pass --resume to continue it or --restart to start over")
        ppo.load_state_dict(existing["ppo"])
        sim_gen.set_state(existing["sim_gen"])
        action_gen.set_state(existing["action_gen"])
        curve, update, wall_before = existing["curve"], existing["update"], existing["wall_s"]

    T = cfg.unroll_steps if cfg.recurrent else 1
    code = io.code_version()  # the code that trains, recorded before anything can change it
    t0 = time.perf_counter()

    def save_checkpoint(finished: bool) -> None:
        wall = wall_before + time.perf_counter() - t0
        state = {"format": "gnc-meta-checkpoint-1", "identity": identity, "ppo": ppo.state_dict(),
                 "sim_gen": sim_gen.get_state(), "action_gen": action_gen.get_state(),
                 "update": update, "curve": curve, "wall_s": wall, "finished": finished}
        io.atomic_write(ckpt_path, lambda p: torch.save(state, p))
        frame = pd.DataFrame(curve)
        io.atomic_write(out_dir / CURVE_FILE, lambda p: frame.to_csv(p, index=False, float_format="%.6g"))

    if update == 0:
        # Warm-up: one rollout of the initial policy fills the observation scaler.
        _, raw = collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update, sim_gen, action_gen, T)
        ppo.scaler.update(raw)

    try:
        while update < cfg.updates:
            t_update = time.perf_counter()
            rollout, raw = collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update,
                                   sim_gen, action_gen, T)
            ppo.scaler.update(raw)
            stats = ppo.update(rollout)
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
            if on_update is not None:
                on_update(row)
            if update % cfg.checkpoint_every == 0 and update < cfg.updates:
                save_checkpoint(finished=False)
    except KeyboardInterrupt:
        save_checkpoint(finished=False)
        raise

    save_checkpoint(finished=True)
    wall = wall_before + time.perf_counter() - t0
    save_policy(out_dir / POLICY_FILE, ppo.policy, ppo.scaler, policy, obs_dim, act_dim,
                extra={"experiment": spec.name, "seed": seed, "updates": update},
                contract=PolicyContract(policy.name, spec.name, observation_record(spec.training_sim), identity))
    frame = pd.DataFrame(curve)
    io.write_json(out_dir / TRAIN_MANIFEST_FILE, {
        **identity, "updates": update, "episodes": update * cfg.episodes_per_update,
        "env_steps": int(frame["env_steps"].sum()) if len(frame) else 0,
        "wall_s": round(wall, 1), "code": code, "environment": io.environment(),
        "threads": torch.get_num_threads(),
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    })
    return TrainResult(out_dir, update, update * cfg.episodes_per_update, wall, False, frame)

