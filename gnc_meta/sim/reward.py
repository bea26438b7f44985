"""Reward and termination as named terms (paper Eq. reward_func; REFERENCE, termination).

The reward of a step is two streams, discounted apart in training:
    shaping  = tracking + effort + bias   (dense)
    terminal = bonus                      (landing bonus)
Each term is a (N,) tensor of `RewardTerms`, so it can be summed per episode and logged.
Termination is three named conditions; `Outcome` is what episodes.csv.gz records.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass

import torch

from gnc_meta.sim.spec import LanderSpec


class Outcome(enum.IntEnum):
    """How an episode ended; the integers and labels are stored in the results."""

    RUNNING = 0
    LANDED = 1
    TIMEOUT = 2
    DIVERGED = 3

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass
class RewardTerms:
    """One step's reward, term by term, (N,) each."""

    tracking: torch.Tensor  # alpha |v - v_targ|
    effort: torch.Tensor  # beta |T| / effort_scale_n
    bias: float | torch.Tensor  # the paper's gamma, constant per step
    bonus: torch.Tensor  # eta if the touchdown is within the landing limits

    @property
    def shaping(self) -> torch.Tensor:
        return self.tracking + self.effort + self.bias

    @property
    def terminal(self) -> torch.Tensor:
        return self.bonus

    def as_tensors(self) -> dict[str, torch.Tensor]:
        """Every term as a (N,) tensor, by name (for per-episode logs)."""
        n = self.tracking.shape[0]
        return {f.name: torch.as_tensor(getattr(self, f.name), dtype=self.tracking.dtype).expand(n)
                for f in dataclasses.fields(self)}


TERM_NAMES = tuple(f.name for f in dataclasses.fields(RewardTerms))


def reward_terms(spec: LanderSpec, v: torch.Tensor, v_targ: torch.Tensor, thrust: torch.Tensor,
                 success: torch.Tensor) -> RewardTerms:
    """The terms on the true state after a step: v, v_targ, thrust (N, 3), success (N,) bool."""
    rew = spec.reward
    return RewardTerms(tracking=rew.alpha * (v - v_targ).norm(dim=-1),
                       effort=rew.beta * thrust.norm(dim=-1) / spec.effort_scale_n,
                       bias=rew.bias,
                       bonus=rew.bonus * success.to(v.dtype))


@dataclass
class Termination:
    """The named end conditions of one step, (N,) bool each; at most one is True per row."""

    landed: torch.Tensor  # touchdown, z < 0 (terminated)
    timeout: torch.Tensor  # time limit (truncated)
    diverged: torch.Tensor  # range grew divergence_m over its running minimum (truncated)

    @property
    def terminated(self) -> torch.Tensor:
        return self.landed

    @property
    def truncated(self) -> torch.Tensor:
        return self.timeout | self.diverged

    @property
    def outcome(self) -> torch.Tensor:
        """(N,) int64 Outcome values."""
        outcome = torch.full(self.landed.shape, int(Outcome.RUNNING), dtype=torch.int64, device=self.landed.device)
        outcome[self.landed] = int(Outcome.LANDED)
        outcome[self.timeout] = int(Outcome.TIMEOUT)
        outcome[self.diverged] = int(Outcome.DIVERGED)
        return outcome


def termination(spec: LanderSpec, landed: torch.Tensor, dist: torch.Tensor, range_min: torch.Tensor,
                t: torch.Tensor) -> Termination:
    """landed (N,) bool, dist = |r| and its running minimum range_min (N,) [m], t (N,) [s]."""
    diverged = ~landed & (dist > range_min + spec.termination.divergence_m)
    timeout = ~landed & ~diverged & (t >= spec.termination.time_limit_s - 1e-9)
    return Termination(landed, timeout, diverged)
