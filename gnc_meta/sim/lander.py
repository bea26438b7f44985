"""Batched 3-DOF lander simulator (paper: 'Mars Landing Environment').

`LanderSim` holds the episodes still running as rows of tensors (batch first).
`step(action)` advances every row by one navigation period; the caller then
either `remove`s finished rows (evaluation, training: finished episodes cost
nothing more) or `reset_rows` them (vector env autoreset).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from gnc_meta.sim import physics
from gnc_meta.sim.shaping import target_velocity
from gnc_meta.sim.spec import LanderSpec

# Episode outcomes, stored per episode in the results.
RUNNING, LANDED, TIMEOUT, DIVERGED = 0, 1, 2, 3
OUTCOME_NAMES = {RUNNING: "running", LANDED: "landed", TIMEOUT: "timeout", DIVERGED: "diverged"}


@dataclass
class Rows:
    """Per-episode tensors of the running episodes; every field has N rows."""

    episode: torch.Tensor  # (N,) int64 index of the episode in its batch
    r: torch.Tensor  # (N, 3) [m] position, target-centred frame
    v: torch.Tensor  # (N, 3) [m/s]
    m: torch.Tensor  # (N,) [kg]
    t: torch.Tensor  # (N,) [s]
    mass0: torch.Tensor  # (N,) [kg] mass at episode start
    v0: torch.Tensor  # (N,) [m/s] shaping-field speed (|v| at start)
    range_min: torch.Tensor  # (N,) [m] running minimum of |r|
    env_accel: torch.Tensor  # (N, 3) [m/s^2] a_env + gravity, per episode
    thrust_scale: torch.Tensor  # (N, 3) engine-failure divisor as a multiplier (1 = healthy)
    bias_r: torch.Tensor  # (N, 3) p_r of experiment 4 (0 = no bias)
    bias_v: torch.Tensor  # (N, 3) p_v
    omega: torch.Tensor  # (N, 3) [rad/s] asteroid rotation (0 on Mars)
    gm: torch.Tensor  # (N,) [m^3/s^2] asteroid G*M (0 on Mars)

    def select(self, mask: torch.Tensor) -> "Rows":
        return Rows(**{f.name: getattr(self, f.name)[mask] for f in dataclasses.fields(self)})

    def assign(self, mask: torch.Tensor, other: "Rows") -> None:
        for f in dataclasses.fields(self):
            getattr(self, f.name)[mask] = getattr(other, f.name)

    def __len__(self) -> int:
        return self.episode.shape[0]


@dataclass
class Observation:
    """What a controller sees: the policy's feature vector and the navigation
    estimate of the state (biased in experiment 4) that DR/DV needs."""

    vector: torch.Tensor  # (N, obs_dim) paper Eq. (obs) [v - v_targ, z, t_go]; asteroid Eq. (aobs) [v - v_targ, t_go]
    position: torch.Tensor  # (N, 3) estimated r [m]
    velocity: torch.Tensor  # (N, 3) estimated v [m/s]
    initial_mass: torch.Tensor  # (N,) true mass at episode start [kg] (DR/DV is given it)


@dataclass
class StepOutput:
    """Result of one navigation period for the rows that were stepped."""

    reward_shaping: torch.Tensor  # (N,) dense stream
    reward_terminal: torch.Tensor  # (N,) landing bonus stream
    terminated: torch.Tensor  # (N,) bool: touchdown (z < 0)
    truncated: torch.Tensor  # (N,) bool: time limit or divergence
    outcome: torch.Tensor  # (N,) int64 RUNNING/LANDED/TIMEOUT/DIVERGED
    success: torch.Tensor  # (N,) bool: touchdown within the landing limits
    thrust: torch.Tensor  # (N, 3) [N] thrust applied during the period

    @property
    def done(self) -> torch.Tensor:
        return self.terminated | self.truncated


class LanderSim:
    """N landing episodes stepped together. All randomness from `generator`."""

    act_dim = 3

    def __init__(self, spec: LanderSpec, num_episodes: int, generator: torch.Generator,
                 dtype: torch.dtype = torch.float64):
        self.spec = spec
        self.dtype = dtype
        self.generator = generator
        self.gravity = torch.tensor(spec.gravity_mps2, dtype=dtype)
        self.obs_dim = spec.obs_dim
        if spec.asteroid is not None:
            self.target = torch.tensor(spec.asteroid.target_position_m, dtype=dtype)
        self.rows = self.sample_rows(num_episodes)
        # Navigation-step positions of each episode (slot = Rows.episode), for the
        # path glideslope; slots are reused by reset_rows, whose t restarts at 0.
        self.path = (torch.zeros(num_episodes, self.max_steps + 1, 3, dtype=dtype)
                     if spec.reward.glideslope == "path" else None)
        self.path_count = torch.zeros(num_episodes, dtype=torch.long)

    # ----- episode start -------------------------------------------------
    def sample_rows(self, n: int, first_episode: int = 0) -> Rows:
        """Draw n initial conditions and per-episode parameters, in a fixed order."""
        spec, g, dt = self.spec, self.generator, self.dtype
        r, v, m = spec.initial.sample(n, g, dt)
        env_accel = spec.disturbance_mps2.sample(n, g, dt) + self.gravity
        if spec.gravity_z_mps2 is not None:
            env_accel[:, 2] += spec.gravity_z_mps2.sample(n, g, dt)[:, 0] - self.gravity[2]
        fail = spec.engine_failure
        failed = torch.rand(n, generator=g, dtype=dt) < fail.probability
        lateral_axis = (torch.rand(n, generator=g, dtype=dt) < 0.5).long()  # 0: x, 1: y
        scale = torch.ones(n, 3, dtype=dt)
        scale[failed, lateral_axis[failed]] = 1.0 / fail.lateral_factor
        scale[failed, 2] = 1.0 / fail.vertical_factor
        bias_r = self._sample_bias(spec.bias.position, n)
        bias_v = self._sample_bias(spec.bias.velocity, n)
        v0 = v.norm(dim=-1) if spec.shaping.v0_mps is None else torch.full((n,), spec.shaping.v0_mps, dtype=dt)
        omega, gm = torch.zeros(n, 3, dtype=dt), torch.zeros(n, dtype=dt)
        if spec.asteroid is not None:  # drawn after everything Mars draws, so Mars streams are unchanged
            ast = spec.asteroid
            omega = ast.rotation_radps.sample(n, g, dt)
            env_accel = env_accel + ast.srp_mps2.sample(n, g, dt)
            gm = ast.gravitational_constant * ast.mass_kg.sample(n, g, dt)[:, 0]
        return Rows(
            episode=torch.arange(first_episode, first_episode + n),
            r=r, v=v, m=m, t=torch.zeros(n, dtype=dt), mass0=m.clone(), v0=v0,
            range_min=r.norm(dim=-1), env_accel=env_accel, thrust_scale=scale,
            bias_r=bias_r, bias_v=bias_v, omega=omega, gm=gm,
        )

    def _sample_bias(self, dist, n: int) -> torch.Tensor:
        if dist is None:
            return torch.zeros(n, 3, dtype=self.dtype)
        p = dist.sample(n, self.generator, self.dtype)
        return p.expand(n, 3).clone() if p.shape[1] == 1 else p

    def reset_rows(self, mask: torch.Tensor) -> None:
        """Start new episodes in the rows where mask is True (vector env autoreset)."""
        k = int(mask.sum())
        if k:
            new = self.sample_rows(k)
            new.episode = self.rows.episode[mask]
            self.rows.assign(mask, new)
            self.path_count[new.episode] = 0

    def remove(self, mask: torch.Tensor) -> None:
        """Drop the rows where mask is True (finished episodes)."""
        if bool(mask.any()):
            self.rows = self.rows.select(~mask)

    def __len__(self) -> int:
        return len(self.rows)

    # ----- observation ----------------------------------------------------
    def estimate(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Navigation estimate of (r, v): the true state, biased in experiment 4."""
        rows, mode = self.rows, self.spec.bias.mode
        if mode == "per_axis":
            return rows.r + rows.bias_r * rows.r.abs(), rows.v + rows.bias_v * rows.v.abs()
        return (rows.r + rows.bias_r * rows.r.norm(dim=-1, keepdim=True),
                rows.v + rows.bias_v * rows.v.norm(dim=-1, keepdim=True))

    def observe(self) -> Observation:
        r_est, v_est = self.estimate()
        v_targ, t_go = target_velocity(r_est, v_est, self.rows.v0, self.spec.shaping)
        parts = [v_est - v_targ, r_est[:, 2:3], t_go.unsqueeze(-1)]
        if not self.spec.observe_altitude:
            del parts[1]
        vector = torch.cat(parts, dim=-1)
        return Observation(vector, r_est, v_est, self.rows.mass0)

    # ----- dynamics -------------------------------------------------------
    def thrust(self, action: torch.Tensor) -> torch.Tensor:
        spec, veh = self.spec, self.spec.vehicle
        if spec.pulsed is not None:
            return physics.pulsed_thrust(action.to(self.dtype), spec.pulsed.thrust_n, spec.pulsed.threshold)
        return physics.mars_thrust(action.to(self.dtype), self.rows.thrust_scale,
                                   veh.thrust_min_n, veh.thrust_max_n)

    def _integrate(self, r, v, m, thrust, mdot):
        """One RK4 step of dt with the thrust held."""
        spec, rows = self.spec, self.rows
        dt, dry = spec.integration.dt_s, spec.vehicle.dry_mass_kg
        if spec.asteroid is None:  # Mars: constant non-thrust acceleration over the hold
            return physics.rk4_step_constant_accel(r, v, m, thrust, mdot, rows.env_accel, dt, dry)
        attractive = spec.asteroid.attractive

        def accel(ri, vi):
            return physics.asteroid_accel(ri, vi, self.target, rows.gm, rows.omega, rows.env_accel, attractive)

        return physics.rk4_step(r, v, m, thrust, mdot, accel, dt, dry)

    def step(self, action: torch.Tensor) -> StepOutput:
        """Hold `action` (N, 3), thrust / T_max, for one navigation period."""
        spec, rows, veh = self.spec, self.rows, self.spec.vehicle
        thrust = self.thrust(action)
        mdot = physics.mass_flow(thrust, veh.isp_s, veh.g_ref_mps2)
        r, v, m, t = rows.r, rows.v, rows.m, rows.t
        dt = spec.integration.dt_s
        if self.path is not None:
            # Rows kept stepping after their end (masked out) must not index past the buffer.
            k = self.path_count[rows.episode].clamp(max=self.max_steps)
            self.path[rows.episode, k] = r
            self.path_count[rows.episode] = k + 1
        landed = r[:, 2] < 0
        for _ in range(spec.integration.substeps):
            r_new, v_new, m_new = self._integrate(r, v, m, thrust, mdot)
            # Sub-stepping stops at touchdown: rows already below z = 0 keep their state.
            keep = landed.unsqueeze(-1)
            r = torch.where(keep, r, r_new)
            v = torch.where(keep, v, v_new)
            m = torch.where(landed, m, m_new)
            t = torch.where(landed, t, t + dt)
            landed = r[:, 2] < 0
        rows.r, rows.v, rows.m, rows.t = r, v, m, t

        # Rewards on the true state after the step (paper Eq. reward_func).
        rew = spec.reward
        v_targ, _ = target_velocity(r, v, rows.v0, spec.shaping)
        shaping = (rew.alpha * (v - v_targ).norm(dim=-1)
                   + rew.beta * thrust.norm(dim=-1) / spec.effort_scale_n + rew.bias)
        success = landed & (r.norm(dim=-1) < rew.r_lim_m) & (v.norm(dim=-1) < rew.v_lim_mps)
        if rew.glideslope_min_deg is not None and bool(success.any()):
            touched = success.clone()
            success[touched] = self.glideslope_deg(touched) > rew.glideslope_min_deg
        terminal = rew.bonus * success.to(self.dtype)

        dist = r.norm(dim=-1)
        rows.range_min = torch.minimum(rows.range_min, dist)
        diverged = ~landed & (dist > rows.range_min + spec.termination.divergence_m)
        timeout = ~landed & ~diverged & (t >= spec.termination.time_limit_s - 1e-9)
        outcome = torch.full_like(rows.episode, RUNNING)
        outcome[landed] = LANDED
        outcome[timeout] = TIMEOUT
        outcome[diverged] = DIVERGED
        return StepOutput(shaping, terminal, landed, timeout | diverged, outcome, success, thrust)

    def terminal_stats(self, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Terminal statistics of the rows in `mask` (call right after `step`)."""
        rows = self.rows.select(mask)
        return {
            "episode": rows.episode,
            "r": rows.r, "v": rows.v,
            "fuel_kg": rows.mass0 - rows.m,
            "glideslope_deg": self.glideslope_deg(mask),
            "time_s": rows.t,
        }

    def glideslope_deg(self, mask: torch.Tensor) -> torch.Tensor:
        """Glideslope of the rows in `mask` at their current state (call right after
        `step`), measured as RewardSpec.glideslope says."""
        rows = self.rows.select(mask)
        if self.path is None:
            return physics.velocity_glideslope_deg(rows.v)
        return physics.path_glideslope_deg(self.path[rows.episode], self.path_count[rows.episode], rows.r,
                                           self.spec.reward.glideslope_ref_height_m)

    @property
    def max_steps(self) -> int:
        """Upper bound on navigation steps per episode."""
        it = self.spec.integration
        return math.ceil(self.spec.termination.time_limit_s / it.nav_period_s) + 1
