"""Training throughput: our PPO (MLP, GRU-1/20/60) vs sb3-contrib RecurrentPPO (run by hand).

    python benchmarks/bench_training.py [--updates 3] [--sb3-steps 4096] [--skip-sb3]
        [--threads 1] [--experiment exp1] [--seed 0] [--sb3-n-steps N] [--results-dir results]
    python benchmarks/bench_training.py --experiment exp3 --policies gru200 --trained --skip-sb3
    python benchmarks/bench_training.py --experiment exp6 --policies gru60 --trained --skip-sb3

Any registered experiment (default policies: its table's learned rows). Each update is split:
the rollout into the sensor's ray casts (the surface's `ray_cast`, eager inside the compiled
step) and the rest (simulator, observation, policy step), the update into the policy epochs and
the value epochs (timed on a one-thread copy of the update when the real one runs them
concurrently). Every figure is wall time, and the CPU time of the process is printed beside the
totals: on a shared machine the CPU time is the steadier figure, and two trainings at once (one
a core) cost their CPU time. The projection is for the row's own budget (exp3: 3,000 updates).

(1) Our trainer (`gnc_meta.learning.ppo`) on the experiment's training simulator,
    for MLP, GRU-1, GRU-20 and GRU-60 (the configurations `gnc-meta train` uses):
    one warm-up rollout fills the observation scaler (as `train.train` does, not
    timed in the totals), then `--updates` PPO updates (collect + PPO.update),
    timing the rollout and the update separately. Reported: env-steps/s of
    training (env steps collected / (rollout + update wall)), mean seconds per
    update, mean env steps per update, and a projection of the paper's budget
    (exp1: 30,000 episodes = 1000 updates) as 1000 * (mean seconds per update).
    The projection is rough: episode lengths (hence steps per update) change as
    the policy learns, so the first few updates are not representative.
    If results/<experiment>/<policy>/learning_curve.csv exists, the real
    training's mean update_s and env_steps per update are printed as well, with
    its projected (or, when finished, actual) total from the sum of update_s.

(2) sb3-contrib's RecurrentPPO ("MlpLstmPolicy") on the same problem through our
    gymnasium env (`gymnasium.make("gnc_meta/Exp1-v0", train=True)`, one episode
    at a time, n_envs=1), with a network of about the same size as ours (see
    `sb3_policy_kwargs`), n_epochs=20 full-batch epochs like ours
    (batch_size = n_steps; sb3's default would be 128) and n_steps=2048 (sb3's
    PPO default; one of our updates is ~3,000 env steps early in training and
    ~9,000 late, when the 30 episodes are longer; the smaller rollout keeps the
    run short; --sb3-n-steps changes it. sb3's train() has a fixed per-epoch
    overhead, so a longer rollout raises its env-steps/s somewhat, but sb3's
    time is dominated by collecting one env step at a time anyway). sb3
    requires a bounded action space, so the env's unbounded Box is re-declared
    as Box(-100, 100) by a pass-through wrapper (see `make_gym_env`).
    `model.learn(total_timesteps=--sb3-steps)` is timed (sb3 rounds up to whole
    rollouts; the steps actually run are reported).

Then the ratios (ours GRU-60 env-steps/s) / (sb3 env-steps/s) and the same for MLP.
Run on an otherwise idle machine for figures to quote: the load average is printed.
"""

from __future__ import annotations

import argparse
import copy
from dataclasses import replace
import functools
import math
import os
import platform
import resource
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

from gnc_meta import experiments
from gnc_meta.common import io, layout
from gnc_meta.common.layout import CURVE_FILE
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.guidance.networks import policy_sizes, value_sizes
from gnc_meta.learning import compiled
from gnc_meta.learning.ppo import PPO, collect, lander_factory
from gnc_meta.learning.train import concurrent_update, config_for, load_checkpoint
from gnc_meta.sim.lander import LanderSim



def label(policy_name: str) -> str:
    pid = parse_policy(policy_name)
    return "MLP" if pid.kind == "mlp" else f"GRU-{pid.steps}"


def learned_policies(exp) -> tuple[str, ...]:
    return tuple(p for p in exp.policies if parse_policy(p).learned)


class Split:
    """Wall and CPU seconds spent in the named functions while installed (`timed`)."""

    def __init__(self):
        self.wall: dict[str, float] = {}

    def timed(self, name: str, fn):
        split = self

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                split.wall[name] = split.wall.get(name, 0.0) + time.perf_counter() - t0
        return wrapper

    def take(self) -> dict[str, float]:
        out, self.wall = self.wall, {}
        return out


SPLIT = Split()


def install_split(spec) -> None:
    """Time the ray casts on the spec's surface and the two halves of PPO.update. Installed on the
    classes before the rollout step is compiled (the casts stay eager there: learning/compiled.py)."""
    from gnc_meta.sim.casters import make_surface

    surface_spec = getattr(spec.observation, "surface", None)
    targets = [(type(make_surface(surface_spec)), "ray_cast", "sensor")] if surface_spec is not None else []
    targets += [(PPO, "_policy_epochs", "policy_epochs"), (PPO, "_value_epochs", "value_epochs")]
    for cls, name, key in targets:
        fn = getattr(cls, name)
        if not getattr(fn, "_bench_split", False):
            setattr(cls, name, SPLIT.timed(key, fn))
            getattr(cls, name)._bench_split = True


# ----- (1) our trainer -------------------------------------------------------
def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def obs_dim_of(spec) -> int:
    """The policy's input width: the spec's obs_dim (newer code) or LanderSim's class constant (older)."""
    dim = getattr(spec, "obs_dim", None)
    return int(dim) if dim is not None else int(LanderSim.obs_dim)


def load_trained(ppo: PPO, trained_dir: Path, exp_name: str, policy_name: str) -> str:
    """Start from a finished training's checkpoint; only its policy and scaler when its critic is
    another network (a row trained before its experiment's critic changed). Says which."""
    state = load_checkpoint(layout.row_dir(trained_dir, exp_name, policy_name) / layout.CHECKPOINT_FILE)["ppo"]
    try:
        ppo.load_state_dict(state)
        return "trained"
    except (RuntimeError, KeyError):
        ppo.policy.load_state_dict(state["policy"])
        ppo.scaler.load_state_dict(state["scaler"])
        return "trained policy, fresh critic"


def bench_ours(exp, policy_name: str, updates: int, seed: int, trained_dir: Path | None = None) -> dict:
    """`trained_dir`: start from that finished training's checkpoint (its results directory),
    so that episodes are as long as late in a real training (about 8,900 env steps an update
    in exp1, against about 3,100 for a fresh policy)."""
    pid = parse_policy(policy_name)
    cfg = config_for(pid, None, exp)  # exactly what `gnc-meta train --policy <name>` trains
    budget_updates = cfg.updates  # paper: 30,000 episodes / 30 = 1000 (exp3: 3000)
    T = cfg.unroll_steps if cfg.recurrent else 1
    torch.manual_seed(seed)  # network initialisation
    ppo = PPO(obs_dim_of(exp.training_sim), LanderSim.act_dim, cfg)
    start = "fresh"
    if trained_dir is not None:
        start = load_trained(ppo, trained_dir, exp.name, policy_name)
    if start == "trained policy, fresh critic":
        # A fresh critic's advantages stop the policy epochs on KL after one or two, where a real
        # training late in its run does all 20 (exp6 GRU-60, 24 December 2026: 19.8 on average);
        # timed with one or two the update looked three times cheaper than it is.
        ppo.cfg = replace(ppo.cfg, kl_early_stop=math.inf)
        start += ", every policy epoch"
    make_sim = lander_factory(exp.training_sim, privileged=cfg.privileged)
    install_split(exp.training_sim)
    sim_gen = torch.Generator().manual_seed(seed)
    action_gen = torch.Generator().manual_seed(seed + 1_000_003)

    # The rollout step `gnc-meta train` would use for the whole budget (gnc_meta.learning.compiled).
    t0 = time.perf_counter()
    step, mode = compiled.rollout_step(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update, budget_updates)
    compile_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    rollout, raw = collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update, sim_gen, action_gen, T, step)
    ppo.update_scalers(rollout, raw)
    if mode != "eager":  # dynamo compiles the code after each graph break when first reached: finish that here
        collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update,
                *[torch.Generator().set_state(g.get_state()) for g in (sim_gen, action_gen)], T, step)
    warmup_s = time.perf_counter() - t0

    concurrent = concurrent_update()  # as `gnc-meta train` decides
    rollout_s, eager_s, update_s, sequential_s, steps, lengths, epochs = [], [], [], [], [], [], []
    split: dict[str, float] = {}

    def add(parts: dict[str, float]) -> None:
        for key, seconds in parts.items():
            split[key] = split.get(key, 0.0) + seconds

    cpu0 = time.process_time()
    for _ in range(updates):
        if mode != "eager":  # the reference: the same rollout, eager, on copies of the generators
            gens = [torch.Generator().set_state(g.get_state()) for g in (sim_gen, action_gen)]
            t0 = time.perf_counter()
            collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update, *gens, T)
            eager_s.append(time.perf_counter() - t0)
        SPLIT.take()
        t0 = time.perf_counter()
        rollout, raw = collect(make_sim, ppo.policy, ppo.scaler, cfg.episodes_per_update,
                               sim_gen, action_gen, T, step)
        ppo.update_scalers(rollout, raw)
        rollout_s.append(time.perf_counter() - t0)
        add({"sensor": SPLIT.take().get("sensor", 0.0)})
        if concurrent:  # the reference: the same update in one thread, on a copy of the agent
            reference = copy.deepcopy(ppo)
            t1 = time.perf_counter()
            reference.update(rollout, concurrent=False)
            sequential_s.append(time.perf_counter() - t1)
            add(SPLIT.take())
            del reference
        t1 = time.perf_counter()
        epochs.append(ppo.update(rollout, concurrent=concurrent).policy_epochs)
        update_s.append(time.perf_counter() - t1)
        if not concurrent:
            add(SPLIT.take())
        steps.append(rollout.steps)
        lengths.append(int(rollout.mask.shape[0]))
    # CPU of the timed loop, less the reference runs' share (their wall fraction of it)
    references = sum(eager_s) + sum(sequential_s)
    loop_wall = references + sum(rollout_s) + sum(update_s)
    cpu_s = (time.process_time() - cpu0) * (1.0 - references / loop_wall if loop_wall else 1.0)
    total = sum(rollout_s) + sum(update_s)
    per_update = total / updates
    mean = lambda key: split.get(key, 0.0) / updates  # noqa: E731
    return {
        "name": policy_name, "label": label(policy_name), "updates": updates, "start": start,
        "episodes_per_update": cfg.episodes_per_update, "budget_updates": budget_updates,
        "policy_params": n_params(ppo.policy), "value_params": n_params(ppo.value),
        "rollout_mode": mode, "compile_s": compile_s, "concurrent_update": concurrent,
        "trim_chunks": getattr(cfg, "trim_chunks", False),  # (older code: no such option)
        "update_vs_sequential": (sum(sequential_s) / sum(update_s)) if sequential_s else 1.0,
        "rollout_vs_eager": (sum(eager_s) / sum(rollout_s)) if eager_s else 1.0,
        "warmup_s": warmup_s, "rollout_s": sum(rollout_s) / updates, "update_s": sum(update_s) / updates,
        "sensor_s": mean("sensor"), "policy_epochs_s": mean("policy_epochs"), "value_epochs_s": mean("value_epochs"),
        "policy_epochs_run": sum(epochs) / updates,
        "cpu_s_per_update": cpu_s / updates, "rollout_length": sum(lengths) / updates,
        "total_s": per_update, "steps": sum(steps), "steps_per_update": sum(steps) / updates,
        "steps_per_s": sum(steps) / total, "rollout_steps_per_s": sum(steps) / sum(rollout_s),
        "projection_s": budget_updates * per_update + compile_s,
        "projection_cpu_s": budget_updates * cpu_s / updates + compile_s,
    }


def real_curve(results_dir: Path, exp_name: str, policy_name: str, budget_updates: int) -> dict | None:
    """Figures of the real training from its learning_curve.csv (None if absent or empty)."""
    path = layout.row_dir(results_dir, exp_name, policy_name) / CURVE_FILE
    if not path.exists():
        return None
    import pandas as pd

    try:
        frame = pd.read_csv(path)
    except Exception as exc:  # a curve being rewritten, or a foreign file
        return {"path": path, "error": str(exc)}
    if frame.empty or not {"update_s", "env_steps"} <= set(frame.columns):
        return {"path": path, "error": "no update_s / env_steps columns or no rows"}
    n = len(frame)
    total = float(frame["update_s"].sum())
    mean = total / n
    finished = n >= budget_updates
    last = frame.tail(min(50, n))
    return {
        "path": path, "updates": n, "mean_update_s": mean,
        "mean_env_steps": float(frame["env_steps"].mean()),
        "steps_per_s": float(frame["env_steps"].sum()) / total if total > 0 else math.nan,
        "last_mean_update_s": float(last["update_s"].mean()),
        "last_mean_env_steps": float(last["env_steps"].mean()), "last_n": len(last),
        "sum_update_s": total, "finished": finished,
        # finished: the actual sum; otherwise the sum so far + the remaining updates at the recent rate
        "total_s": total if finished else total + (budget_updates - n) * float(last["update_s"].mean()),
    }


# ----- (2) sb3-contrib RecurrentPPO ------------------------------------------
def sb3_policy_kwargs(obs_dim: int = 5):
    """MlpLstmPolicy shaped like our networks.

    Ours, policy: 5 -> 50 tanh -> GRU 38 -> 30 tanh -> 3 (+ a free log-variance);
          value:  5 -> 50 tanh -> GRU 15 -> 5 tanh -> 1.
    sb3:  features extractor Linear(5, 50)+tanh, separate for actor and critic
          (share_features_extractor=False), then a separate LSTM of 38 units each
          (shared_lstm=False, enable_critic_lstm=True), then net_arch pi=[30], vf=[5]
          (tanh), then action_net 30 -> 3 and value_net 5 -> 1. Same layers and
          widths as ours, except that (a) the recurrent cell is an LSTM (4 gates vs
          the GRU's 3) and (b) sb3 gives the critic the same LSTM width as the actor
          (38, ours 15). The parameter counts are printed.
    """
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn

    class Tanh50(BaseFeaturesExtractor):
        def __init__(self, observation_space: spaces.Box, features_dim: int = 50):
            super().__init__(observation_space, features_dim)
            self.net = nn.Sequential(nn.Linear(int(observation_space.shape[0]), features_dim), nn.Tanh())

        def forward(self, obs):
            return self.net(obs)

    _, h1, h2, h3, _ = policy_sizes(obs_dim, LanderSim.act_dim)  # exp1: 50, 38, 30
    return dict(features_extractor_class=Tanh50, features_extractor_kwargs=dict(features_dim=h1),
                share_features_extractor=False, lstm_hidden_size=h2, n_lstm_layers=1,
                net_arch=dict(pi=[h3], vf=[value_sizes(obs_dim)[3]]), activation_fn=nn.Tanh, shared_lstm=False,
                enable_critic_lstm=True, log_std_init=-0.5)  # ours: log-variance -1 = log-std -0.5


ACTION_BOUND = 100.0


def make_gym_env(exp_name: str):
    """Our registered env, with the action space given finite bounds for sb3.

    LanderEnv's action space is unbounded on purpose (the simulator norm-clips
    the thrust), but stable-baselines3 asserts that a Box action space is
    bounded. The wrapper only declares Box(-ACTION_BOUND, ACTION_BOUND) and
    passes actions through unchanged; sb3 clips to it, which with |a| = 1 =
    T_max is transparent in practice (ours does not clip either)."""
    import gymnasium
    import numpy as np

    import gnc_meta.envs as envs

    class FiniteActionBox(gymnasium.ActionWrapper):
        def __init__(self, env):
            super().__init__(env)
            shape = env.action_space.shape
            self.action_space = gymnasium.spaces.Box(-ACTION_BOUND, ACTION_BOUND, shape, np.float32)

        def action(self, action):
            return action

    eid = envs.env_id(exp_name)
    try:
        env, desc = gymnasium.make(eid, train=True), f"{eid} (train=True: the training simulator)"
    except TypeError:
        env, desc = gymnasium.make(eid), f"{eid} (default: the test simulator; train=True not supported)"
    return FiniteActionBox(env), desc + f", action space declared Box(+-{ACTION_BOUND:g}) for sb3"


def bench_sb3(exp_name: str, total_steps: int, n_steps: int, seed: int) -> dict:
    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.callbacks import BaseCallback

    class Timing(BaseCallback):
        """Wall time of each rollout (collect_rollouts) and each train() between them."""

        def __init__(self):
            super().__init__()
            self.marks: list[tuple[str, float]] = []

        def _on_rollout_start(self):
            self.marks.append(("start", time.perf_counter()))

        def _on_rollout_end(self):
            self.marks.append(("end", time.perf_counter()))

        def _on_step(self):
            return True

    env, env_desc = make_gym_env(exp_name)
    kwargs = sb3_policy_kwargs(int(env.observation_space.shape[0]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box spaces: gymnasium/sb3 bound warnings
        model = RecurrentPPO("MlpLstmPolicy", env, n_steps=n_steps, batch_size=n_steps, n_epochs=20,
                             gamma=0.995, policy_kwargs=kwargs, device="cpu", seed=seed, verbose=0)
        pol = model.policy
        actor = (n_params(pol.pi_features_extractor) + n_params(pol.lstm_actor)
                 + n_params(pol.mlp_extractor.policy_net) + n_params(pol.action_net) + pol.log_std.numel())
        critic = (n_params(pol.vf_features_extractor) + n_params(pol.lstm_critic)
                  + n_params(pol.mlp_extractor.value_net) + n_params(pol.value_net))
        cb = Timing()
        t0 = time.perf_counter()
        model.learn(total_timesteps=total_steps, callback=cb)
        wall = time.perf_counter() - t0
    marks = cb.marks + [("start", t0 + wall)]
    rollout_s = [b - a for (ka, a), (kb, b) in zip(marks, marks[1:]) if ka == "start" and kb == "end"]
    train_s = [b - a for (ka, a), (kb, b) in zip(marks, marks[1:]) if ka == "end" and kb == "start"]
    steps = int(model.num_timesteps)
    episodes = None
    monitor = getattr(model, "ep_info_buffer", None)
    if monitor is not None and len(monitor) and len(monitor) < monitor.maxlen:
        episodes = len(monitor)  # completed episodes (exact while under the buffer's maxlen)
    env.close()
    arch = (f"Linear({pol.observation_space.shape[0]},{kwargs['features_extractor_kwargs']['features_dim']})+tanh"
            f" -> LSTM {kwargs['lstm_hidden_size']}")
    arch = (f"{arch} -> {kwargs['net_arch']['pi']} tanh -> {LanderSim.act_dim} (actor); "
            f"{arch} -> {kwargs['net_arch']['vf']} tanh -> 1 (critic)")
    return {"arch": arch, "env": env_desc, "n_steps": n_steps, "batch_size": n_steps, "n_epochs": 20,
            "requested": total_steps, "steps": steps, "wall_s": wall, "steps_per_s": steps / wall,
            "rollouts": len(rollout_s), "rollout_s": statistics.mean(rollout_s) if rollout_s else math.nan,
            "train_s": statistics.mean(train_s) if train_s else math.nan,
            "rollout_steps_per_s": steps / sum(rollout_s) if rollout_s else math.nan,
            "episodes": episodes, "actor_params": actor, "critic_params": critic}


# ----- output ----------------------------------------------------------------
def table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(header, widths)))]
    lines.append("  ".join("-" * w for w in widths))
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    return "\n".join(lines)


def hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "n/a"
    h, rem = divmod(int(round(seconds)), 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def machine_info() -> str:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:
        load = "%.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        load = "n/a"
    versions = [f"python {platform.python_version()}", f"torch {torch.__version__}"]
    for mod in ("gymnasium", "stable_baselines3", "sb3_contrib"):
        try:
            versions.append(f"{mod} {__import__(mod).__version__}")
        except ImportError:
            versions.append(f"{mod} (not installed)")
    return (f"machine: {io.cpu_model()}; os.cpu_count()={os.cpu_count()}, usable CPUs={usable}; "
            f"torch threads={torch.get_num_threads()} (interop {torch.get_num_interop_threads()})\n"
            f"load average (1/5/15 min) at start: {load}\n" + ", ".join(versions))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", default="exp1", help="experiment name (default: exp1)")
    parser.add_argument("--updates", type=int, default=3, help="timed PPO updates per policy (default 3)")
    parser.add_argument("--sb3-steps", type=int, default=4096,
                        help="total_timesteps of RecurrentPPO.learn (default 4096; rounded up to whole rollouts)")
    parser.add_argument("--sb3-n-steps", type=int, default=2048,
                        help="RecurrentPPO n_steps = batch_size (default 2048)")
    parser.add_argument("--skip-sb3", action="store_true", help="do not run sb3-contrib RecurrentPPO")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    parser.add_argument("--policies", default=None,
                        help="comma-separated policies of ours (default: the experiment's learned rows)")
    parser.add_argument("--results-dir", type=Path, default=Path("results"),
                        help="where real trainings' learning curves are looked for (default results)")
    parser.add_argument("--trained", action="store_true",
                        help="start each policy from its finished training in --results-dir (late-training episode lengths)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, metavar="PATH",
                        help="also write the figures as JSON: per case env_steps_per_s, s_per_update, "
                             "projected_30k_min, ratio_vs_sb3 (same run), plus the load average")
    args = parser.parse_args(argv)
    code = io.code_version()  # the code that runs, before a commit can move HEAD
    if args.updates < 1 or args.sb3_steps < 1 or args.threads < 1:
        parser.error("--updates, --sb3-steps and --threads must be >= 1")
    if args.sb3_n_steps < 2:
        parser.error("--sb3-n-steps must be >= 2")
    exp = experiments.get(args.experiment)
    policies = ([p.strip() for p in args.policies.split(",") if p.strip()] if args.policies
                else list(learned_policies(exp)))
    for p in policies:
        parse_policy(p)
    torch.set_num_threads(args.threads)

    print(f"Training throughput on {exp.name} (training simulator), seed {args.seed}")
    print(machine_info())
    print()

    # (1) ours
    ours = []
    for name in policies:
        r = bench_ours(exp, name, args.updates, args.seed, args.results_dir if args.trained else None)
        ours.append(r)
        print(f"  ours {r['label']:<7} warm-up {r['warmup_s']:.2f} s, {args.updates} updates: "
              f"rollout {r['rollout_s']:.2f} s ({r['rollout_mode']}, {r['rollout_vs_eager']:.2f}x the eager "
              f"rollout, compile + check {r['compile_s']:.1f} s) + update {r['update_s']:.2f} s per update "
              f"({'concurrent' if r['concurrent_update'] else 'one thread'}, {r['update_vs_sequential']:.2f}x one thread), "
              f"{r['steps_per_update']:,.0f} env steps/update ({r['start']})", flush=True)
    budget = ours[0]["budget_updates"] if ours else 1000
    eps = ours[0]["episodes_per_update"] if ours else 30
    print()
    print(f"(1) Our PPO, {args.updates} timed updates each after one warm-up rollout "
          f"({eps} episodes per update, lockstep batched LanderSim)")
    rows = [[r["label"], f"{r['policy_params']:,}/{r['value_params']:,}", f"{r['steps_per_update']:,.0f}",
             f"{r['rollout_s']:.3f}", f"{r['update_s']:.3f}", f"{r['total_s']:.3f}",
             f"{r['rollout_vs_eager']:.2f}", f"{r['rollout_steps_per_s']:,.0f}", f"{r['steps_per_s']:,.0f}",
             hms(r["projection_s"])]
            for r in ours]
    print(table(["policy", "params pi/v", "steps/upd", "rollout s", "update s", "total s",
                 "rollout x eager", "rollout steps/s", "train steps/s", f"x{budget} upd"], rows))
    print(f"  projection = {budget} updates ({budget * eps:,} episodes, the paper's budget) x mean total s "
          "per update. Rough: episode lengths change as the policy learns (early updates here "
          "may be shorter or longer than late ones), and the PPO epochs stop early on KL.")
    print()
    print("    Where an update's time goes (wall s per update; the epochs timed on a one-thread copy when "
          "the real update is concurrent)")
    rows = [[r["label"], f"{r['rollout_length']:,.0f}", f"{r['rollout_s']:.3f}", f"{r['sensor_s']:.3f}",
             f"{r['rollout_s'] - r['sensor_s']:.3f}", f"{r['update_s']:.3f}", f"{r['policy_epochs_s']:.3f}",
             f"{r['value_epochs_s']:.3f}", f"{r['policy_epochs_run']:.1f}", "yes" if r["trim_chunks"] else "no",
             f"{r['cpu_s_per_update']:.3f}", hms(r["projection_cpu_s"])] for r in ours]
    print(table(["policy", "lockstep steps", "rollout", "sensor", "sim+policy", "update", "policy epochs",
                 "value epochs", "epochs run", "trimmed", "CPU s/upd", f"CPU x{budget}"], rows))
    print("  lockstep steps: the rollout's length (its longest episode). sensor: the ray casts; sim+policy: "
          "the rest of the rollout (simulator, observation, policy step, bookkeeping). CPU s/upd: the "
          "process's CPU time per timed update (both threads), what a training costs beside another. "
          "epochs run: policy epochs per update (a trained policy with a fresh critic is made to run all "
          "of them, as late real trainings do).")

    # real trainings
    print()
    print(f"    Real trainings ({args.results_dir / exp.name}/<policy>/{CURVE_FILE}); these are the real figures")
    real_rows = []
    real_steps: dict[str, float] = {}  # mean env steps per update of each finished real training
    bench_rate = {r["name"]: r["steps_per_s"] for r in ours}
    for name in policies:
        rc = real_curve(args.results_dir, exp.name, name, budget)
        if rc is None:
            real_rows.append([label(name), "-", "-", "-", "-", "-", "-", "no learning curve", "-"])
        elif "error" in rc:
            real_rows.append([label(name), "-", "-", "-", "-", "-", "-", f"unreadable: {rc['error']}", "-"])
        else:
            rate = bench_rate.get(name)
            real_steps[name] = rc["mean_env_steps"]
            real_rows.append([
                label(name), f"{rc['updates']:,}", f"{rc['mean_update_s']:.3f}", f"{rc['mean_env_steps']:,.0f}",
                f"{rc['last_mean_update_s']:.3f}/{rc['last_mean_env_steps']:,.0f}", f"{rc['steps_per_s']:,.0f}",
                hms(rc["sum_update_s"]),
                ("actual " if rc["finished"] else "projected ") + hms(rc["total_s"]),
                hms(budget * rc["mean_env_steps"] / rate) if rate else "-"])
    print(table(["policy", "updates", "mean update_s", "mean steps/upd", "last<=50 s/steps",
                 "steps/s", "sum update_s", f"total for {budget} upd", "bench rate x real steps"], real_rows))
    print("  update_s is collect + PPO update (no checkpoint I/O). Projected = sum so far + remaining "
          "updates x mean update_s of the last <=50. 'bench rate x real steps' = "
          f"{budget} x the real mean env steps per update / this run's training env-steps/s "
          "(the projection above, corrected for the real episode lengths). Trainings that ran concurrently "
          "with each other (or with this benchmark) were slowed by the contention.")

    # (2) sb3
    sb3 = None
    if not args.skip_sb3:
        try:
            import sb3_contrib  # noqa: F401
        except ImportError:
            print("\n(2) sb3-contrib not installed: skipped")
        else:
            ref = next((r for r in ours if r["name"] == "gru60"), ours[0] if ours else None)
            n_steps = args.sb3_n_steps
            sb3 = bench_sb3(exp.name, args.sb3_steps, n_steps, args.seed)
            print()
            print("(2) sb3-contrib RecurrentPPO('MlpLstmPolicy'), n_envs=1, through " + sb3["env"])
            note = "sb3's PPO default, " if sb3["n_steps"] == 2048 else ""
            print(f"    n_steps={sb3['n_steps']} ({note}n_envs=1; one of our updates is ~3,000 steps "
                  "early in training and ~9,000 late (30 longer episodes); a smaller rollout keeps this run "
                  "short. train() has a fixed per-epoch overhead, so a longer rollout would raise sb3's "
                  "steps/s somewhat; collection dominates)")
            print(f"    batch_size={sb3['batch_size']} "
                  f"(full rollout, like our full-batch epochs; sb3's default is 128), n_epochs=20, device=cpu")
            print(f"    net: {sb3['arch']}; separate extractors and LSTMs")
            print(f"    params actor/critic {sb3['actor_params']:,}/{sb3['critic_params']:,} ("
                  + (f"ours {ref['label']}: {ref['policy_params']:,}/{ref['value_params']:,}" if ref else "ours: n/a")
                  + "; LSTM has 4 gates to the GRU's 3, and sb3's critic LSTM is as wide as the actor's)")
            episodes = f", {sb3['episodes']} episodes" if sb3["episodes"] else ""
            print(f"    learn(total_timesteps={sb3['requested']:,}) ran {sb3['steps']:,} steps in "
                  f"{sb3['rollouts']} rollouts{episodes}: {sb3['wall_s']:.2f} s, "
                  f"{sb3['steps_per_s']:,.0f} env-steps/s (rollout {sb3['rollout_s']:.2f} s + train "
                  f"{sb3['train_s']:.2f} s per rollout; {sb3['rollout_steps_per_s']:,.0f} steps/s collecting)")

    # (3) summary
    print()
    print("(3) Summary (training env-steps/s = env steps collected / wall of collecting + updating)")
    rows = [[f"ours {r['label']}", f"{r['steps']:,}", f"{r['rollout_s'] * r['updates'] + r['update_s'] * r['updates']:.2f}",
             f"{r['steps_per_s']:,.0f}", f"{r['total_s']:.2f}", hms(r["projection_s"])] for r in ours]
    if sb3 is not None:
        mean_steps = statistics.mean(r["steps_per_update"] for r in ours) if ours else sb3["n_steps"]
        sb3_proj = budget * mean_steps / sb3["steps_per_s"]
        rows.append(["sb3 RecurrentPPO (LSTM)", f"{sb3['steps']:,}", f"{sb3['wall_s']:.2f}",
                     f"{sb3['steps_per_s']:,.0f}", f"{sb3['rollout_s'] + sb3['train_s']:.2f}", hms(sb3_proj)])
    print(table(["trainer", "env steps", "wall s", "env-steps/s", "s/update", f"x{budget} upd"], rows))
    if sb3 is not None:
        print(f"  sb3's 'x{budget} upd' = {budget} x our mean env steps per update ({mean_steps:,.0f}) "
              "/ sb3 env-steps/s: the same number of env steps at sb3's rate.")
        for name in ("gru60", "mlp"):
            r = next((x for x in ours if x["name"] == name), None)
            if r is not None:
                print(f"  ratio ours {r['label']} / sb3 RecurrentPPO env-steps/s: "
                      f"{r['steps_per_s'] / sb3['steps_per_s']:,.1f}x")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS: {peak:,.1f} MiB; command: {' '.join([Path(sys.argv[0]).name] + sys.argv[1:])}")
    if args.json is not None:
        write_json(args.json, exp.name, args, ours, sb3, real_steps, code)


def write_json(path: Path, experiment: str, args, ours: list[dict], sb3: dict | None,
               real_steps: dict[str, float], code: dict) -> None:
    """The benchmark's figures as one JSON file (README's performance table comes from it).
    `real_steps`: a committed training's mean env steps per update, by policy, for the
    projection at real episode lengths (a fresh policy's episodes are a third as long)."""

    cases = []
    for r in ours:
        per_update = r["rollout_s"] + r["update_s"]
        cases.append({"case": r["name"], "env_steps_per_s": round(r["steps_per_s"], 1),
                      "s_per_update": round(per_update, 4), "rollout": r["rollout_mode"],
                      "rollout_vs_eager": round(r["rollout_vs_eager"], 2), "compile_s": round(r["compile_s"], 1),
                      "update_vs_sequential": round(r["update_vs_sequential"], 2),
                      "projected_30k_min": round(30_000 / r["episodes_per_update"] * per_update / 60, 2),
                      "projected_30k_min_at_real_lengths": (
                          round(30_000 / r["episodes_per_update"] * real_steps[r["name"]] / r["steps_per_s"] / 60, 2)
                          if r["name"] in real_steps else None),
                      "ratio_vs_sb3": round(r["steps_per_s"] / sb3["steps_per_s"], 2) if sb3 else None,
                      "start": r["start"], "steps_per_update": round(r["steps_per_update"]),
                      "rollout_length": round(r["rollout_length"]), "trim_chunks": r["trim_chunks"],
                      "split_s": {k: round(r[k + "_s"], 4) for k in ("rollout", "sensor", "update", "policy_epochs",
                                                                     "value_epochs")},
                      "cpu_s_per_update": round(r["cpu_s_per_update"], 4),
                      "budget_updates": r["budget_updates"],
                      "projected_budget_min": round(r["projection_s"] / 60, 1),
                      "projected_budget_cpu_min": round(r["projection_cpu_s"] / 60, 1)})
    if sb3 is not None:
        cases.append({"case": "sb3-recurrentppo", "env_steps_per_s": round(sb3["steps_per_s"], 1),
                      "s_per_update": round(sb3["rollout_s"] + sb3["train_s"], 4), "projected_30k_min": None,
                      "ratio_vs_sb3": 1.0})
    io.write_json(path, {"benchmark": "training", "experiment": experiment, "updates": args.updates,
                         "threads": args.threads, "loadavg_1_5_15": list(os.getloadavg()),
                         "machine": machine_info(), "code": code, "cases": cases})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
