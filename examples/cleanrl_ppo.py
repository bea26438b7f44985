"""PPO in one file, CleanRL style (after cleanrl/ppo_continuous_action.py), on experiment 1
(engine failure) through the batched vector environment:

    python examples/cleanrl_ppo.py --total-timesteps 3000000 --out exp1_cleanrl_ppo.pt2
    gnc-meta evaluate exp1 --policy-file exp1_cleanrl_ppo.pt2   # row ext-exp1_cleanrl_ppo
    gnc-meta table exp1

`gym.make_vec(..., vectorization_mode="vector_entry_point")` gives ONE batched simulator
whose rows are the environments (no subprocesses, no Python loop over environments).
It is asked for Gymnasium 1.x's same-step autoreset: when a row finishes, the observation
returned is already the next episode's first, and terminated | truncated marks the step
that ended the episode, the convention CleanRL's GAE loop expects. (Gymnasium's vector
observation wrappers need next-step autoreset, the default, so observations are
normalised here by the agent itself, as CleanRL's NormalizeObservation would.)

At the end the deterministic policy (observation normalisation folded in, actions clipped
to the Box(-1, 1) action space) is written as a torch.export program, which
`gnc-meta evaluate --policy-file` runs on the 10,000 test episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
from torch.distributions.normal import Normal

import gnc_meta

gym.register_envs(gnc_meta)


@dataclass
class Args:
    env_id: str = "gnc_meta/Exp1-v0"
    """any gnc_meta/<Name>-v0; trained on its training environment (train=True)"""
    seed: int = 0
    """seed of the environments and of the network's initial weights"""
    total_timesteps: int = 3_000_000
    """environment steps in all"""
    num_envs: int = 32
    """episodes stepped together (the rows of one batched simulator)"""
    num_steps: int = 128
    """steps per environment per update (an episode lasts about 300)"""
    learning_rate: float = 3e-4
    """Adam step size, annealed linearly to 0"""
    gamma: float = 0.995
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    num_minibatches: int = 32
    """minibatches per epoch"""
    update_epochs: int = 10
    """epochs over each rollout"""
    clip_coef: float = 0.2
    """PPO clip range"""
    ent_coef: float = 0.0
    """entropy bonus weight"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient clipping norm"""
    out: str = "exp1_cleanrl_ppo.pt2"
    """where the trained policy goes (a torch.export program)"""


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Args):
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    return Args(**vars(parser.parse_args(argv)))


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(),
                                    layer_init(nn.Linear(64, 64)), nn.Tanh(), layer_init(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(),
                                        layer_init(nn.Linear(64, 64)), nn.Tanh(),
                                        layer_init(nn.Linear(64, act_dim), std=0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def get_value(self, x):
        return self.critic(x)

    def get_action_and_value(self, x, action=None):
        mean = self.actor_mean(x)
        probs = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


class ObsNormalizer:
    """Running mean and variance of the observations (gymnasium's RunningMeanStd update)."""

    def __init__(self, dim: int):
        self.mean, self.var, self.count = torch.zeros(dim), torch.ones(dim), 1e-4

    def update(self, x: torch.Tensor) -> None:
        mean, var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta, total = mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / (self.var + 1e-8).sqrt()).clamp(-10.0, 10.0)


class DeployedPolicy(nn.Module):
    """What is exported: raw float32 observations (N, obs_dim) -> actions (N, 3) in [-1, 1]."""

    def __init__(self, actor_mean: nn.Module, norm: ObsNormalizer):
        super().__init__()
        self.actor_mean = actor_mean
        self.register_buffer("obs_mean", norm.mean.clone())
        self.register_buffer("obs_std", (norm.var + 1e-8).sqrt())

    def forward(self, obs):
        x = ((obs - self.obs_mean) / self.obs_std).clamp(-10.0, 10.0)
        return self.actor_mean(x).clamp(-1.0, 1.0)


def export(agent: Agent, norm: ObsNormalizer, path: str) -> None:
    policy = DeployedPolicy(agent.actor_mean, norm).eval()
    obs_dim = policy.obs_mean.shape[0]
    program = torch.export.export(policy, (torch.zeros(2, obs_dim),),
                                  dynamic_shapes=({0: torch.export.Dim("batch")},))
    torch.export.save(program, path)


def main(argv: list[str] | None = None) -> Agent:
    args = parse_args(argv)
    batch_size = args.num_envs * args.num_steps
    minibatch_size = batch_size // args.num_minibatches
    num_iterations = max(1, args.total_timesteps // batch_size)
    torch.manual_seed(args.seed)

    envs = gym.make_vec(args.env_id, num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode="same_step", train=True)
    obs_dim, act_dim = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    low, high = envs.single_action_space.low, envs.single_action_space.high

    agent = Agent(obs_dim, act_dim)
    norm = ObsNormalizer(obs_dim)  # exported with the policy
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    obs = torch.zeros((args.num_steps, args.num_envs, obs_dim))
    actions = torch.zeros((args.num_steps, args.num_envs, act_dim))
    logprobs = torch.zeros((args.num_steps, args.num_envs))
    rewards = torch.zeros((args.num_steps, args.num_envs))
    dones = torch.zeros((args.num_steps, args.num_envs))
    values = torch.zeros((args.num_steps, args.num_envs))

    start_time, global_step = time.time(), 0
    next_raw, _ = envs.reset(seed=args.seed)
    next_raw, next_done = torch.as_tensor(next_raw), torch.zeros(args.num_envs)
    norm.update(next_raw)
    next_obs = norm(next_raw)
    for iteration in range(1, num_iterations + 1):
        optimizer.param_groups[0]["lr"] = (1.0 - (iteration - 1.0) / num_iterations) * args.learning_rate
        r_f, v_f = [], []
        for step in range(args.num_steps):
            global_step += args.num_envs
            obs[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
            values[step], actions[step], logprobs[step] = value.flatten(), action, logprob
            next_raw, reward, terminated, truncated, infos = envs.step(np.clip(action.numpy(), low, high))
            rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
            next_raw = torch.as_tensor(next_raw)
            norm.update(next_raw)
            next_obs = norm(next_raw)
            next_done = torch.as_tensor(terminated | truncated, dtype=torch.float32)
            if "final_info" in infos:  # terminal statistics of the rows that just finished
                finished = infos["_final_info"]
                r_f += list(infos["final_info"]["r_f_norm_m"][finished])
                v_f += list(infos["final_info"]["v_f_norm_mps"][finished])

        # GAE; like CleanRL, a truncated episode (time limit) is treated as terminal.
        with torch.no_grad():
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards)
            lastgaelam = 0
            for t in reversed(range(args.num_steps)):
                nextnonterminal = 1.0 - (next_done if t == args.num_steps - 1 else dones[t + 1])
                nextvalues = next_value if t == args.num_steps - 1 else values[t + 1]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
            returns = advantages + values

        b_obs, b_actions = obs.reshape(-1, obs_dim), actions.reshape(-1, act_dim)
        b_logprobs, b_advantages = logprobs.reshape(-1), advantages.reshape(-1)
        b_returns, b_values = returns.reshape(-1), values.reshape(-1)
        b_inds = np.arange(batch_size)
        for _ in range(args.update_epochs):
            np.random.default_rng(iteration).shuffle(b_inds)
            for start in range(0, batch_size, minibatch_size):
                mb = b_inds[start:start + minibatch_size]
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                ratio = (newlogprob - b_logprobs[mb]).exp()
                mb_adv = b_advantages[mb]
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio,
                                    -mb_adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)).mean()
                v_loss = 0.5 * ((newvalue.view(-1) - b_returns[mb]) ** 2).mean()
                loss = pg_loss - args.ent_coef * entropy.mean() + v_loss * args.vf_coef
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

        landed = f"|r_f| {np.mean(r_f):7.1f} m  |v_f| {np.mean(v_f):6.2f} m/s over {len(r_f)} episodes" if r_f else ""
        print(f"update {iteration}/{num_iterations}  step {global_step}  "
              f"{int(global_step / (time.time() - start_time))} steps/s  {landed}", flush=True)

    envs.close()
    export(agent, norm, args.out)
    print(f"wrote {args.out}; test it with: gnc-meta evaluate {args.env_id.split('/')[1].rsplit('-v', 1)[0].lower()} "
          f"--policy-file {args.out}")
    return agent


if __name__ == "__main__":
    main()
