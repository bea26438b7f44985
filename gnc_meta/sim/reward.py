"""Reward and termination as named terms (paper Eq. reward_func; REFERENCE, termination).

The reward of a step is two streams, discounted apart in training:
    shaping  = tracking + effort + bias   (dense)
    terminal = bonus + constraint         (landing bonus; exp3's glideslope-constraint penalty)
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
    GLIDESLOPE = 4  # left the glideslope constraint's cone (exp3)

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
    constraint: float | torch.Tensor = 0.0  # the glideslope constraint's penalty where it ended the episode

    @property
    def shaping(self) -> torch.Tensor:
        return self.tracking + self.effort + self.bias

    @property
    def terminal(self) -> torch.Tensor:
        return self.bonus + self.constraint

    def as_tensors(self) -> dict[str, torch.Tensor]:
        """Every term as a (N,) tensor, by name (for per-episode logs)."""
        n = self.tracking.shape[0]
        return {f.name: torch.as_tensor(getattr(self, f.name), dtype=self.tracking.dtype).expand(n)
                for f in dataclasses.fields(self)}


TERM_NAMES = tuple(f.name for f in dataclasses.fields(RewardTerms))


def glideslope_violated(spec: LanderSpec, r: torch.Tensor, landed: torch.Tensor) -> torch.Tensor | None:
    """(N,) bool: above the target plane and outside the constraint's cone z >= ratio |r_xy|;
    None where the spec has no constraint."""
    gc = spec.glideslope_constraint
    if gc is None:
        return None
    return ~landed & (r[:, 2] < gc.min_ratio * r[:, :2].norm(dim=-1))


def reward_terms(spec: LanderSpec, v: torch.Tensor, v_targ: torch.Tensor, thrust: torch.Tensor,
                 success: torch.Tensor, violated: torch.Tensor | None = None) -> RewardTerms:
    """The terms on the true state after a step: v, v_targ, thrust (N, 3), success (N,) bool,
    `violated` (N,) bool from `glideslope_violated` (None: no constraint)."""
    rew = spec.reward
    constraint = 0.0 if violated is None else spec.glideslope_constraint.penalty * violated.to(v.dtype)
    return RewardTerms(tracking=rew.alpha * (v - v_targ).norm(dim=-1),
                       effort=rew.beta * thrust.norm(dim=-1) / spec.effort_scale_n,
                       bias=rew.bias,
                       bonus=rew.bonus * success.to(v.dtype),
                       constraint=constraint)


@dataclass
class Termination:
    """The named end conditions of one step, (N,) bool each; at most one is True per row."""

    landed: torch.Tensor  # touchdown, z < 0 (terminated)
    timeout: torch.Tensor  # time limit (truncated)
    diverged: torch.Tensor  # range grew divergence_m over its running minimum (truncated)
    glideslope: torch.Tensor | None = None  # left the glideslope constraint's cone (terminated; exp3)

    @property
    def terminated(self) -> torch.Tensor:
        return self.landed if self.glideslope is None else self.landed | self.glideslope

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
        if self.glideslope is not None:
            outcome[self.glideslope] = int(Outcome.GLIDESLOPE)
        return outcome


def termination(spec: LanderSpec, landed: torch.Tensor, dist: torch.Tensor, range_min: torch.Tensor,
                t: torch.Tensor, violated: torch.Tensor | None = None) -> Termination:
    """landed (N,) bool, dist = |r| and its running minimum range_min (N,) [m], t (N,) [s],
    `violated` (N,) bool from `glideslope_violated` (None: no constraint; it ends before the others)."""
    running = ~landed if violated is None else ~landed & ~violated
    diverged = running & (dist > range_min + spec.termination.divergence_m)
    timeout = running & ~diverged & (t >= spec.termination.time_limit_s - 1e-9)
    return Termination(landed, timeout, diverged, violated)
