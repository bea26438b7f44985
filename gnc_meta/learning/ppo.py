"""PPO as the paper describes it (section 'Meta-RL Problem Formulation'), with the
authors' choices where it is silent (REFERENCE: 'PPO and networks').

Rollouts of `episodes_per_update` episodes run in lockstep on the batched
simulator, so the buffer is naturally time-major and padded: (L, E, ...) with
a mask of the steps each episode actually took.
"""

from __future__ import annotations

import functools
import math
import operator
import threading
from dataclasses import dataclass, replace
from typing import Callable, NamedTuple

import torch

from gnc_meta.guidance import GRU_INIT
from gnc_meta.guidance.networks import ObsScaler, PolicyNet, ValueNet
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.sensors import POLICY_OBSERVATION, PRIVILEGED_FEATURES
from gnc_meta.sim.spec import LanderSpec


@dataclass(frozen=True)
class TrainConfig:
    """Every hyper-parameter of training; defaults are the paper's / the authors' values."""

    episodes: int = 30_000
    """Training budget in episodes (paper: 30,000 for exp1, 2, 4, 5)."""
    episodes_per_update: int = 30
    """Episodes collected per PPO update (paper: 30; the authors' code used 31)."""
    unroll_steps: int = 1
    """T: the GRU is unrolled T steps in training (truncated BPTT); 1 = no BPTT."""
    recurrent: bool = True
    """GRU layer 2 (meta-RL) or a plain tanh layer (the paper's 'RL' MLP)."""
    gamma_shaping: float = 0.95
    """Discount of the dense shaping-reward stream."""
    gamma_terminal: float = 0.995
    """Discount of the terminal landing-bonus stream."""
    scale_streams: bool = True
    """Multiply each stream's discounted return by (1 - gamma) (the authors' choice)."""
    policy_epochs: int = 20
    """Full-batch policy epochs per update."""
    value_epochs: int = 20
    """Full-batch value epochs per update."""
    policy_lr: float = 9e-4
    """Policy Adam learning rate, divided by sqrt(h2) and times the servo's multiplier."""
    value_lr: float = 9e-3
    """Value Adam learning rate, divided by sqrt(h2 of the value net)."""
    kl_target: float = 0.001
    """KL divergence targeted between updates (paper)."""
    kl_early_stop: float = 4.0
    """Stop the policy epochs early once KL > kl_early_stop * kl_target."""
    clip_init: float = 0.1
    """Initial PPO clip parameter epsilon."""
    clip_min: float = 0.01
    clip_max: float = 0.5
    lr_multiplier_min: float = 0.1
    lr_multiplier_max: float = 10.0
    value_clip: float = 0.5
    """Clip of the value update around the previous prediction."""
    grad_norm_clip: float = 30.0
    log_var_init: float = -1.0
    """Initial log-variance of the Gaussian policy."""
    log_var_lr_scale: float = 6.0
    """Learning rate of the log-variance relative to the policy's (how fast exploration can shrink).
    The authors store the log-variance as a k-row matrix summed over its rows,
    k = floor(10 * h3 / 48) = 6 for every network of the paper (h3 = 10 * act_dim = 30);
    each row takes the same Adam step, so the sum moves k times the policy rate (REFERENCE)."""
    rescale_before_update: bool = False
    """Fit each update on the rollout's observations rescaled by the scaler that the rollout
    just updated, with the old log-probabilities recomputed on them (the authors' code, per
    issue 9). Tried on exp1 GRU-20 at the full budget: no measurable effect (docs/findings.md),
    so off. False: fit on the observations as the policy saw them."""
    gru_init: str = GRU_INIT
    """Xavier-normal draw of the GRU weights (gnc_meta.guidance.GRU_INITS): "stacked", one draw
    over each of nn.GRU's stacked gate matrices, as the authors' code does (REFERENCE.md), or
    "per_gate", each gate's block on its own (our earlier reading; on exp1 it made the failure
    corner's misses rarer and exp2's touchdowns faster, docs/findings.md)."""
    critic_input: str = POLICY_OBSERVATION
    """What the value network sees: "observation", the policy's own (scaled by its scaler), or a
    named set of ground-truth features (sensors.PRIVILEGED_FEATURES, e.g. "shaping") with a
    running scaler of its own. The paper is silent; the authors' exp6 critic sees "shaping"
    (REFERENCE; ExperimentSpec.critic_input sets it per experiment). Only the policy is deployed."""
    critic_recurrent: bool | None = None
    """Whether the value network's layer 2 is a GRU; None: as the policy's. It is unrolled as
    the policy is (T = 1 for an MLP policy). The authors' exp6 critic is a GRU for every policy."""
    trim_chunks: bool = False
    """Train each update on the chunks cut to the steps their episodes ran, in a few groups of
    similar lengths (`trimmed`), rather than on the full T-step chunks with the steps after each
    episode's end masked out. The same loss and gradients, summed in another order, so equal to
    float tolerance, not bit for bit: at T = 200 a third of exp3's padded batch is after the
    episodes' ends. ExperimentSpec.trim_chunks sets it per experiment (on for the sensor
    experiments; off for the Mars and asteroid rows, which keep the arithmetic they were trained with)."""
    checkpoint_every: int = 20
    """Write a checkpoint every this many updates (and at the end)."""

    def __post_init__(self):
        if self.unroll_steps < 1:
            raise ValueError(f"unroll_steps must be >= 1, got {self.unroll_steps}")
        if self.episodes < 1 or self.episodes_per_update < 1:
            raise ValueError("episodes and episodes_per_update must be >= 1")
        if self.critic_input != POLICY_OBSERVATION and self.critic_input not in PRIVILEGED_FEATURES:
            raise ValueError(f"critic_input must be {POLICY_OBSERVATION!r} or one of {sorted(PRIVILEGED_FEATURES)}, "
                             f"got {self.critic_input!r}")

    @property
    def updates(self) -> int:
        return math.ceil(self.episodes / self.episodes_per_update)

    @property
    def privileged(self) -> str | None:
        """The privileged feature set the critic sees (None: the policy's observation)."""
        return None if self.critic_input == POLICY_OBSERVATION else self.critic_input

    @property
    def value_recurrent(self) -> bool:
        return self.recurrent if self.critic_recurrent is None else self.critic_recurrent


@dataclass
class Rollout:
    """Time-major buffers (L, E, ...); L padded to a multiple of the unroll length."""

    obs: torch.Tensor  # (L, E, obs_dim) scaled observations the policy saw
    raw_obs: torch.Tensor  # (L, E, obs_dim) float64, the same before scaling
    action: torch.Tensor  # (L, E, act_dim)
    logp: torch.Tensor  # (L, E)
    reward_shaping: torch.Tensor  # (L, E)
    reward_terminal: torch.Tensor  # (L, E)
    mask: torch.Tensor  # (L, E) bool: the episode was running at this step
    h_policy: torch.Tensor | None  # (L, E, H) policy hidden state before each step
    stats: "EpisodeStats"  # terminal statistics of the E episodes
    raw_privileged: torch.Tensor | None = None  # (L, E, d) float64 ground-truth features (privileged critic)
    critic_obs: torch.Tensor | None = None  # (L, E, d) what the value net sees, scaled (PPO.update_scalers)

    @property
    def steps(self) -> int:
        return int(self.mask.sum())


@dataclass
class EpisodeStats:
    """Terminal statistics of a rollout's E episodes."""

    r_f: torch.Tensor  # (E,) [m] |r| at the end
    v_f: torch.Tensor  # (E,) [m/s] |v| at the end
    success: torch.Tensor  # (E,) bool: landed within the limits


def lander_factory(spec: LanderSpec, device: torch.device | str | None = None, privileged: str | None = None
                   ) -> Callable[[int, torch.Generator], LanderSim]:
    """Simulators of `spec` that also observe the `privileged` features (TrainConfig.privileged)."""
    return lambda n, generator: LanderSim(spec, n, generator, device=device, privileged=privileged)


class StepRecord(NamedTuple):
    """What `collect` keeps of one lockstep step."""

    raw: torch.Tensor  # (E, obs_dim) observation before scaling
    obs: torch.Tensor  # (E, obs_dim) scaled, as the policy saw it
    h: torch.Tensor | None  # policy GRU state after the step
    action: torch.Tensor
    logp: torch.Tensor
    reward_shaping: torch.Tensor  # float32
    reward_terminal: torch.Tensor  # float32
    done: torch.Tensor
    success: torch.Tensor
    privileged: torch.Tensor | None  # (E, d) ground-truth features before the step (None: not asked for)


def policy_step(sim, policy: PolicyNet, scaler: ObsScaler, h: torch.Tensor | None, noise: torch.Tensor,
                std: torch.Tensor) -> StepRecord:
    """One lockstep navigation step of a stochastic rollout: observe, scale, act with
    `noise` (drawn by the caller, so the random stream is the same compiled or not),
    step the simulator. The unit `collect` compiles (gnc_meta.learning.compiled); it returns
    only what `collect` keeps, so that the compiled step allocates no unused outputs."""
    seen = sim.observe()
    raw = seen.vector
    x = scaler(raw)
    mean, h = policy(x.unsqueeze(1), h)
    mean = mean.squeeze(1)
    action = mean + std * noise
    out = sim.step(action)
    return StepRecord(raw, x, h, action, policy.log_prob(mean, action), out.reward_shaping.float(),
                      out.reward_terminal.float(), out.done, out.success, getattr(seen, "privileged", None))


def collect(make_sim: Callable, policy: PolicyNet, scaler: ObsScaler, episodes: int,
            sim_gen: torch.Generator, action_gen: torch.Generator, unroll: int,
            step: Callable = policy_step) -> tuple[Rollout, torch.Tensor]:
    """Run `episodes` stochastic episodes in lockstep on make_sim(episodes, sim_gen)
    (a LanderSim, or anything with its observe / step / terminal_stats). Returns
    the rollout and the raw observations (M, obs_dim) of the running steps, for the scaler.
    Everything runs on the policy's device; the random draws come from the (CPU)
    generators, so a seed gives the same rollout on every device. `step` is
    `policy_step` or its compiled form (gnc_meta.learning.compiled).

    With only a few dozen rows the cost of a step is per-operation overhead,
    not arithmetic, so finished rows keep stepping (masked out) instead of
    being gathered away."""
    sim = make_sim(episodes, sim_gen)
    device = policy.log_var.device
    recurrent = policy.trunk.recurrent
    h = torch.zeros(1, episodes, policy.trunk.hidden_size, device=device) if recurrent else None
    std = (0.5 * policy.log_var.detach()).exp()
    act_dim = policy.log_var.shape[0]
    obs_l, raw_obs_l, act_l, logp_l, rs_l, rt_l, mask_l, h_l, priv_l = [], [], [], [], [], [], [], [], []
    r_f = torch.zeros(episodes, 3, dtype=torch.float64, device=device)
    v_f = torch.zeros(episodes, 3, dtype=torch.float64, device=device)
    success = torch.zeros(episodes, dtype=torch.bool, device=device)
    alive = torch.ones(episodes, dtype=torch.bool, device=device)
    with torch.no_grad():
        while bool(alive.any()):
            if recurrent:
                h_l.append(h[0])
            noise = torch.randn((episodes, act_dim), generator=action_gen).to(device)
            rec = step(sim, policy, scaler, h, noise, std)
            h = rec.h
            raw_obs_l.append(rec.raw)
            obs_l.append(rec.obs)
            act_l.append(rec.action)
            logp_l.append(rec.logp)
            rs_l.append(rec.reward_shaping)
            rt_l.append(rec.reward_terminal)
            if rec.privileged is not None:
                priv_l.append(rec.privileged)
            mask_l.append(alive.clone())
            ended = rec.done & alive
            if bool(ended.any()):
                stats = sim.terminal_stats(ended)
                r_f[ended], v_f[ended] = stats.r, stats.v
                success[ended] = rec.success[ended]
                alive &= ~ended
    length = len(mask_l)
    padded = math.ceil(length / unroll) * unroll
    mask = torch.stack(mask_l)

    def stack(items):
        t = torch.stack(items) * (mask.view(length, episodes, *([1] * (items[0].dim() - 1))))
        if padded > length:
            t = torch.cat([t, torch.zeros((padded - length,) + t.shape[1:], dtype=t.dtype, device=t.device)])
        return t

    rollout = Rollout(
        obs=stack(obs_l), raw_obs=stack(raw_obs_l), action=stack(act_l), logp=stack(logp_l),
        reward_shaping=stack(rs_l), reward_terminal=stack(rt_l),
        mask=stack(mask_l).bool(), h_policy=stack(h_l) if recurrent else None,
        stats=EpisodeStats(r_f=r_f.norm(dim=-1), v_f=v_f.norm(dim=-1), success=success),
        raw_privileged=stack(priv_l) if priv_l else None,
    )
    return rollout, torch.stack(raw_obs_l)[mask]  # the running steps' raw observations, step by step


def discounted_returns(rewards: torch.Tensor, mask: torch.Tensor, gamma: float) -> torch.Tensor:
    """sum_{l >= k} gamma^(l-k) r_l within each episode; rewards, mask (L, E) -> (L, E)."""
    out = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    r = rewards * mask
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = r[t] + gamma * running * mask[t]
        out[t] = running
    return out * mask


def value_targets(rollout: Rollout, cfg: TrainConfig) -> torch.Tensor:
    """Sum of the two discounted reward streams, each optionally scaled by (1 - gamma)."""
    mask = rollout.mask.float()
    g_s = discounted_returns(rollout.reward_shaping, mask, cfg.gamma_shaping)
    g_t = discounted_returns(rollout.reward_terminal, mask, cfg.gamma_terminal)
    if cfg.scale_streams:
        g_s, g_t = (1 - cfg.gamma_shaping) * g_s, (1 - cfg.gamma_terminal) * g_t
    return g_s + g_t


def chunk(x: torch.Tensor, unroll: int) -> torch.Tensor:
    """(L, E, ...) with L = K*T -> (K*E, T, ...): T-step chunks, batch first."""
    L, E = x.shape[:2]
    k = L // unroll
    y = x.reshape(k, unroll, E, *x.shape[2:]).transpose(1, 2)  # (K, E, T, ...)
    return y.reshape(k * E, unroll, *x.shape[2:])


def chunk_start(h: torch.Tensor, unroll: int) -> torch.Tensor:
    """Hidden state at the first step of each chunk: (L, E, H) -> (1, K*E, H)."""
    return h[::unroll].reshape(1, -1, h.shape[-1])


class ClipServo:
    """Servo the clip parameter (and a learning-rate multiplier) to the KL target (REFERENCE)."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.clip = cfg.clip_init
        self.lr_multiplier = 1.0

    def update(self, kl: float) -> None:
        cfg = self.cfg
        if kl < cfg.kl_target / 2:
            self.clip = min(self.clip * 1.5, cfg.clip_max)
            if self.clip > 0.25:
                self.lr_multiplier = min(self.lr_multiplier * 1.5, cfg.lr_multiplier_max)
        elif kl > cfg.kl_target * 2:
            self.clip = max(self.clip / 1.5, cfg.clip_min)
            if self.clip <= 0.02:
                self.lr_multiplier = max(self.lr_multiplier / 1.5, cfg.lr_multiplier_min)

    def state_dict(self) -> dict:
        return {"clip": self.clip, "lr_multiplier": self.lr_multiplier}

    def load_state_dict(self, state: dict) -> None:
        self.clip, self.lr_multiplier = state["clip"], state["lr_multiplier"]


@dataclass
class Chunks:
    """A rollout cut into T-step chunks, batch first (the B chunks whose episode was
    running at their first step): what one PPO update trains on, as one or more such groups
    (`trimmed`). An episode's steps in a chunk are a prefix of it: a chunk's mask is 1 then 0."""

    obs: torch.Tensor  # (B, T, obs_dim) scaled observations
    critic_obs: torch.Tensor  # (B, T, d) what the value net sees (`obs` itself unless privileged)
    action: torch.Tensor  # (B, T, act_dim)
    logp: torch.Tensor  # (B, T) log-probability under the rollout's policy
    mask: torch.Tensor  # (B, T) float: 1 where the episode was running
    target: torch.Tensor  # (B, T) value targets (discounted returns)
    h_pi: torch.Tensor | None  # (1, B, H) policy GRU state at each chunk's start (None: MLP)
    h_v: torch.Tensor | None  # (1, B, H) value GRU state at each chunk's start

    def take(self, rows: torch.Tensor, steps: int) -> Chunks:
        """The chunks `rows`, cut to their first `steps` steps."""
        cut = lambda x: x[rows, :steps].contiguous()  # noqa: E731
        hidden = lambda h: None if h is None else h[:, rows].contiguous()  # noqa: E731
        return Chunks(obs=cut(self.obs), critic_obs=cut(self.critic_obs), action=cut(self.action),
                      logp=cut(self.logp), mask=cut(self.mask), target=cut(self.target),
                      h_pi=hidden(self.h_pi), h_v=hidden(self.h_v))


TRIM_GROUP_COST_STEPS = 300
"""What one more group costs (its own forward and backward calls each epoch), in padded steps of
work: about 1 ms against about 3 us a step on this project's CPUs (benchmarks/bench_training.py)."""
TRIM_MAX_GROUPS = 4


def trimmed(data: Chunks) -> list[Chunks]:
    """`data` as the groups `TrainConfig.trim_chunks` trains on: the full-length chunks, then the
    shorter ones (at most one an episode: its last) sorted by length and split where that saves
    more padded steps than a group costs; each group cut to its longest chunk. `[data]` when
    cutting saves nothing."""
    T = data.mask.shape[1]
    lengths = data.mask.sum(1).long()
    full = torch.nonzero(lengths == T).squeeze(-1)
    short = torch.nonzero(lengths < T).squeeze(-1)
    short = short[torch.argsort(lengths[short], descending=True, stable=True)]
    ls = lengths[short].tolist()
    # best[g][j]: least padded steps of short[:j] in g groups (a group [i, j) is ls[i] wide).
    m = len(ls)
    inf = float("inf")
    best = [[0.0] + [inf] * m]
    cut_at: list[list[int]] = [[0] * (m + 1)]
    for g in range(1, TRIM_MAX_GROUPS):
        row, where = [0.0] + [inf] * m, [0] * (m + 1)
        for j in range(1, m + 1):
            for i in range(j):
                cost = best[g - 1][i] + (j - i) * ls[i] + TRIM_GROUP_COST_STEPS
                if cost < row[j]:
                    row[j], where[j] = cost, i
        best.append(row)
        cut_at.append(where)
    groups = min(range(1, TRIM_MAX_GROUPS), key=lambda g: best[g][m]) if m else 0
    steps = full.numel() * T + best[groups][m] - TRIM_GROUP_COST_STEPS * groups  # the groups' padded steps
    extra_groups = groups + (full.numel() > 0) - 1
    if steps + TRIM_GROUP_COST_STEPS * extra_groups >= (full.numel() + m) * T:
        return [data]
    pieces = [data.take(full, T)] if full.numel() else []
    bounds, j = [], m
    for g in range(groups, 0, -1):
        i = cut_at[g][j]
        bounds.append((i, j))
        j = i
    for i, j in reversed(bounds):
        pieces.append(data.take(short[i:j], ls[i]))
    return pieces


def total(parts) -> torch.Tensor:
    """The sum of per-group tensors; one group's own value unchanged (bit for bit as untrimmed)."""
    return functools.reduce(operator.add, parts)


@dataclass
class UpdateStats:
    kl: float
    clip: float
    lr_multiplier: float
    policy_epochs: int
    value_loss: float
    explained_variance: float
    """1 - Var(target - V) / Var(target) over the update's steps, V before the value epochs."""


class PPO:
    """Networks, optimisers and the update rule."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TrainConfig, device: torch.device | str | None = None):
        self.cfg = cfg
        # Built on the CPU (the same initial weights for a seed everywhere), then moved.
        self.policy = PolicyNet(obs_dim, act_dim, cfg.recurrent, cfg.log_var_init, cfg.gru_init).to(device)
        critic_dim = PRIVILEGED_FEATURES[cfg.privileged].dim if cfg.privileged else obs_dim
        self.value = ValueNet(critic_dim, cfg.value_recurrent, cfg.gru_init).to(device)
        self.scaler = ObsScaler(obs_dim).to(device)
        # A privileged critic's features have their own scales: their own running scaler.
        self.critic_scaler = ObsScaler(critic_dim).to(device) if cfg.privileged else None
        self.base_policy_lr = cfg.policy_lr / math.sqrt(self.policy.trunk.hidden_size)
        self.policy_opt = torch.optim.Adam([
            {"params": list(self.policy.trunk.parameters()), "lr_scale": 1.0},
            {"params": [self.policy.log_var], "lr_scale": cfg.log_var_lr_scale},
        ], lr=self.base_policy_lr)
        self.value_opt = torch.optim.Adam(self.value.parameters(),
                                          lr=cfg.value_lr / math.sqrt(self.value.trunk.hidden_size))
        self.servo = ClipServo(cfg)

    def _chunks(self, rollout: Rollout) -> Chunks:
        T = self.cfg.unroll_steps if self.cfg.recurrent else 1
        mask = chunk(rollout.mask, T)  # (B, T)
        keep = mask[:, 0]  # a chunk is used if its episode was running at its first step
        h_v = self.value_hidden(rollout)
        obs = chunk(rollout.obs, T)[keep]
        return Chunks(
            obs=obs, critic_obs=obs if rollout.critic_obs is None else chunk(rollout.critic_obs, T)[keep],
            action=chunk(rollout.action, T)[keep],
            logp=chunk(rollout.logp, T)[keep], mask=mask[keep].float(),
            target=chunk(value_targets(rollout, self.cfg), T)[keep],
            h_pi=chunk_start(rollout.h_policy, T)[:, keep] if rollout.h_policy is not None else None,
            h_v=chunk_start(h_v, T)[:, keep] if h_v is not None else None,
        )

    def value_hidden(self, rollout: Rollout) -> torch.Tensor | None:
        """The value GRU's hidden state before each step, from one pass over whole episodes."""
        if not self.cfg.value_recurrent:
            return None
        obs = (rollout.obs if rollout.critic_obs is None else rollout.critic_obs).transpose(0, 1)  # (E, L, d)
        with torch.no_grad():
            y = torch.tanh(self.value.trunk.l1(obs))
            hs, _ = self.value.trunk.l2(y)  # (E, L, H): state after each step
        h_before = torch.cat([torch.zeros_like(hs[:, :1]), hs[:, :-1]], dim=1)
        return h_before.transpose(0, 1)  # (L, E, H)

    def update_scalers(self, rollout: Rollout, raw: torch.Tensor) -> None:
        """After a rollout: scale a privileged critic's features with its scaler as it was during
        the rollout (as the policy's observations were), then merge the rollout's running steps
        (`raw`: the policy's raw observations, `collect`) into both scalers."""
        if self.critic_scaler is not None:
            mask = rollout.mask.unsqueeze(-1)
            rollout.critic_obs = (self.critic_scaler(rollout.raw_privileged) * mask).to(rollout.obs.device)
            self.critic_scaler.update(rollout.raw_privileged[rollout.mask])
        self.scaler.update(raw)

    def update(self, rollout: Rollout, concurrent: bool = False) -> UpdateStats:
        """One PPO update. `concurrent`: run the value epochs in a second thread beside the
        policy epochs. They share nothing, so the result is bit-identical; it is faster only
        when a core is free (`train.concurrent_update`)."""
        cfg = self.cfg
        if cfg.rescale_before_update:
            mask = rollout.mask.unsqueeze(-1)
            obs = self.scaler(rollout.raw_obs) * mask
            critic_obs = None if self.critic_scaler is None else self.critic_scaler(rollout.raw_privileged) * mask
            rollout = replace(rollout, obs=obs.to(rollout.obs.device), critic_obs=critic_obs)
        data = self._chunks(rollout)
        groups = trimmed(data) if cfg.trim_chunks else [data]
        n = total(g.mask.sum() for g in groups)

        with torch.no_grad():
            v_old = [self.value(g.critic_obs, g.h_v)[0] for g in groups]
        adv = [g.target - v for g, v in zip(groups, v_old)]
        a_mean = total((a * g.mask).sum() for a, g in zip(adv, groups)) / n
        a_std = (total(((a - a_mean) ** 2 * g.mask).sum() for a, g in zip(adv, groups)) / n).sqrt()
        adv = [(a - a_mean) / (a_std + 1e-6) for a in adv]

        if concurrent:
            value_result: list = []
            threads = torch.get_num_threads()

            def value_thread():
                # A new thread starts with OpenMP's default thread count (every core); its
                # spinning pool would then slow the next rollout. Use the caller's.
                torch.set_num_threads(threads)
                try:
                    value_result.append(self._value_epochs(groups, v_old))
                except BaseException as err:  # re-raised in the caller's thread
                    value_result.append(err)

            worker = threading.Thread(target=value_thread, name="ppo-value-epochs", daemon=True)
            worker.start()
            kl, epochs = self._policy_epochs(groups, adv)
            worker.join()
            if isinstance(value_result[0], BaseException):
                raise value_result[0]
            value_loss = value_result[0]
        else:
            kl, epochs = self._policy_epochs(groups, adv)
            value_loss = self._value_epochs(groups, v_old)

        t_mean = total((g.target * g.mask).sum() for g in groups) / n
        t_var = total((((g.target - t_mean) ** 2) * g.mask).sum() for g in groups) / n
        r = [g.target - v for g, v in zip(groups, v_old)]
        r_mean = total((x * g.mask).sum() for x, g in zip(r, groups)) / n
        r_var = total((((x - r_mean) ** 2) * g.mask).sum() for x, g in zip(r, groups)) / n
        explained = float(1.0 - r_var / t_var.clamp_min(1e-12))
        return UpdateStats(kl, self.servo.clip, self.servo.lr_multiplier, epochs, value_loss, explained)

    def _policy_epochs(self, groups: list[Chunks], adv: list[torch.Tensor]) -> tuple[float, int]:
        """Clipped surrogate, early stop on KL, then the clip servo. Returns (KL, epochs run)."""
        cfg = self.cfg
        n = total(g.mask.sum() for g in groups)
        for group in self.policy_opt.param_groups:
            group["lr"] = self.base_policy_lr * self.servo.lr_multiplier * group["lr_scale"]
        eps = self.servo.clip
        kl, epochs = 0.0, 0
        for epoch in range(cfg.policy_epochs + 1):
            logps = [self.policy.log_prob(self.policy(g.obs, g.h_pi)[0], g.action) for g in groups]
            # KL of the policy as it stands (after `epoch` steps): one forward serves both.
            if epoch == 0 and cfg.rescale_before_update:
                for g, logp in zip(groups, logps):
                    g.logp = logp.detach()  # the unchanged policy on the rescaled observations
            kl = float(0.5 * total((((logp.detach() - g.logp) ** 2) * g.mask).sum()
                                   for logp, g in zip(logps, groups)) / n)
            if epoch == cfg.policy_epochs or kl > cfg.kl_early_stop * cfg.kl_target:
                break
            surrogate = []
            for logp, g, a in zip(logps, groups, adv):
                ratio = torch.exp(logp - g.logp)
                surrogate.append((torch.minimum(ratio * a, ratio.clamp(1 - eps, 1 + eps) * a) * g.mask).sum())
            loss = -total(surrogate) / n
            self.policy_opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.grad_norm_clip)
            self.policy_opt.step()
            epochs = epoch + 1
        self.servo.update(kl)
        return kl, epochs

    def _value_epochs(self, groups: list[Chunks], v_old: list[torch.Tensor]) -> float:
        """Clipped squared error to the discounted returns. Returns the last epoch's loss."""
        cfg = self.cfg
        n = total(g.mask.sum() for g in groups)
        value_loss = 0.0
        for _ in range(cfg.value_epochs):
            errors = []
            for g, old in zip(groups, v_old):
                v, _ = self.value(g.critic_obs, g.h_v)
                v_clipped = old + (v - old).clamp(-cfg.value_clip, cfg.value_clip)
                errors.append((torch.maximum((v - g.target) ** 2, (v_clipped - g.target) ** 2) * g.mask).sum())
            loss = total(errors) / n
            self.value_opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.value.parameters(), cfg.grad_norm_clip)
            self.value_opt.step()
            value_loss = float(loss.detach())
        return value_loss

    def state_dict(self) -> dict:
        state = {"policy": self.policy.state_dict(), "value": self.value.state_dict(),
                 "scaler": self.scaler.state_dict(), "policy_opt": self.policy_opt.state_dict(),
                 "value_opt": self.value_opt.state_dict(), "servo": self.servo.state_dict()}
        if self.critic_scaler is not None:
            state["critic_scaler"] = self.critic_scaler.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state["policy"])
        self.value.load_state_dict(state["value"])
        self.scaler.load_state_dict(state["scaler"])
        self.policy_opt.load_state_dict(state["policy_opt"])
        self.value_opt.load_state_dict(state["value_opt"])
        self.servo.load_state_dict(state["servo"])
        if self.critic_scaler is not None:
            self.critic_scaler.load_state_dict(state["critic_scaler"])
