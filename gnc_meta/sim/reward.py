"""Reward and termination as named terms (paper Eq. reward_func; REFERENCE, termination).

The reward of a step is two streams, discounted apart in training:
    shaping  = tracking + effort + bias   (dense)
    terminal = bonus                      (landing bonus)
plus exp3's glideslope constraint, constraint_margin (dense, near its limit) and constraint (where
it ended the episode), in the stream its spec names (the authors': shaping; the cone reading:
terminal). Each term is a (N,) tensor of `RewardTerms`, so it can be summed per episode and logged.
Termination is named conditions; `Outcome` is what episodes.csv.gz records.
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
    GLIDESLOPE = 4  # ended by exp3's glideslope constraint (either measure, GlideslopeConstraint)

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
    constraint_margin: float | torch.Tensor = 0.0  # the glideslope constraint's dense term near its limit
    constraint: float | torch.Tensor = 0.0  # the glideslope constraint's penalty where it ended the episode
    # Which stream the two constraint terms go to (GlideslopeConstraint.stream); not a term.
    constraint_stream: str = dataclasses.field(default="shaping", metadata={"term": False})

    @property
    def _constraint(self) -> float | torch.Tensor:
        return self.constraint_margin + self.constraint

    @property
    def shaping(self) -> torch.Tensor:
        dense = self.tracking + self.effort + self.bias
        return dense + self._constraint if self.constraint_stream == "shaping" else dense

    @property
    def terminal(self) -> torch.Tensor:
        return self.bonus + self._constraint if self.constraint_stream == "terminal" else self.bonus

    def as_tensors(self) -> dict[str, torch.Tensor]:
        """Every term as a (N,) tensor, by name (for per-episode logs)."""
        n = self.tracking.shape[0]
        return {name: torch.as_tensor(getattr(self, name), dtype=self.tracking.dtype).expand(n)
                for name in TERM_NAMES}


TERM_NAMES = tuple(f.name for f in dataclasses.fields(RewardTerms) if f.metadata.get("term", True))


def glideslope_violated(spec: LanderSpec, gs: torch.Tensor | None, landed: torch.Tensor) -> torch.Tensor | None:
    """(N,) bool: the glideslope constraint ends the episode, its ratio gs (N,) below min_ratio;
    the path ratio at touchdown too (REFERENCE), the cone reading only above the target plane.
    None where the spec has no constraint."""
    gc = spec.glideslope_constraint
    if gc is None:
        return None
    below = gs < gc.min_ratio
    return below & ~landed if gc.measure == "cone" else below


def constraint_margin(spec: LanderSpec, gs: torch.Tensor | None) -> float | torch.Tensor:
    """(N,) the constraint's dense term: -exp(-max(0, gs - min_ratio) / tau) where gs < min_ratio
    + margin (-1 at or below the limit, -exp(-margin / tau) at its edge), else 0; 0.0 where the
    spec has no constraint or no margin."""
    gc = spec.glideslope_constraint
    if gc is None or gc.margin is None:
        return 0.0
    near = -torch.exp(-(gs - gc.min_ratio).clamp_min(0.0) / gc.tau)
    return torch.where(gs < gc.min_ratio + gc.margin, near, torch.zeros_like(gs))


def reward_terms(spec: LanderSpec, v: torch.Tensor, v_targ: torch.Tensor, thrust: torch.Tensor,
                 success: torch.Tensor, gs: torch.Tensor | None = None,
                 violated: torch.Tensor | None = None) -> RewardTerms:
    """The terms on the true state after a step: v, v_targ, thrust (N, 3), success (N,) bool;
    the constraint's ratio gs (N,) and `violated` (N,) bool from `glideslope_violated` (None: no
    constraint)."""
    rew, gc = spec.reward, spec.glideslope_constraint
    constraint = 0.0 if violated is None else gc.penalty * violated.to(v.dtype)
    return RewardTerms(tracking=rew.alpha * (v - v_targ).norm(dim=-1),
                       effort=rew.beta * thrust.norm(dim=-1) / spec.effort_scale_n,
                       bias=rew.bias,
                       bonus=rew.bonus * success.to(v.dtype),
                       constraint_margin=constraint_margin(spec, gs),
                       constraint=constraint,
                       constraint_stream=gc.stream if gc is not None else "shaping")


@dataclass
class Termination:
    """The named end conditions of one step, (N,) bool each; at most one is True per row."""

    landed: torch.Tensor  # touchdown, z < 0, that the glideslope constraint did not end (terminated)
    timeout: torch.Tensor  # time limit (truncated)
    diverged: torch.Tensor  # range grew divergence_m over its running minimum (truncated)
    glideslope: torch.Tensor | None = None  # ended by the glideslope constraint (terminated; exp3)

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
    `violated` (N,) bool from `glideslope_violated` (None: no constraint; it ends before the
    others, a touchdown included)."""
    if violated is not None:
        landed = landed & ~violated
    running = ~landed if violated is None else ~landed & ~violated
    diverged = running & (dist > range_min + spec.termination.divergence_m)
    timeout = running & ~diverged & (t >= spec.termination.time_limit_s - 1e-9)
    return Termination(landed, timeout, diverged, violated)
