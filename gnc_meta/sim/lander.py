"""Batched 3-DOF lander simulator (paper: 'Mars Landing Environment').

`LanderSim` holds the episodes still running as rows of tensors (batch first):
each row's `LanderState` (what evolves) and `EpisodeParams` (what the episode drew,
gnc_meta.sim.state). The observation comes from the spec's observer
(gnc_meta.sim.observation), the reward and the end of an episode from named terms
(gnc_meta.sim.reward).
`step(action)` advances every row by one navigation period; the caller then
either `remove`s finished rows (evaluation, training: finished episodes cost
nothing more) or `reset_rows` them (vector env autoreset).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from gnc_meta.sim import physics, state as state_mod
from gnc_meta.sim.observation import make_observer, privileged_observer
from gnc_meta.sim.reward import Outcome, RewardTerms, Termination, glideslope_violated, reward_terms, termination
from gnc_meta.sim.shaping import target_velocity
from gnc_meta.sim.spec import LanderSpec
from gnc_meta.sim.state import EpisodeParams, LanderState, NavEstimate

# Navigation steps the path glideslope's reference is first looked for in (LanderSim._glideslope).
RECENT_PATH_STEPS = 16

# Episode outcomes, stored per episode in the results (gnc_meta.sim.reward.Outcome).
RUNNING, LANDED, TIMEOUT, DIVERGED, GLIDESLOPE = (int(o) for o in Outcome)
OUTCOME_NAMES = {int(o): o.label for o in Outcome}


@dataclass
class Rows:
    """The running episodes: state and parameters, N rows each."""

    episode: torch.Tensor  # (N,) int64 index of the episode in its batch
    state: LanderState
    params: EpisodeParams

    def select(self, mask: torch.Tensor) -> "Rows":
        return state_mod.select(self, mask)

    def assign(self, mask: torch.Tensor, other: "Rows") -> None:
        state_mod.assign(self, mask, other)

    def __len__(self) -> int:
        return self.episode.shape[0]


@dataclass
class Observation:
    """What a controller sees: the policy's feature vector and the navigation
    estimate of the state (biased in experiment 4) that DR/DV needs."""

    vector: torch.Tensor  # (N, obs_dim) from the spec's observation (gnc_meta.sim.observation)
    position: torch.Tensor  # (N, 3) estimated r [m]
    velocity: torch.Tensor  # (N, 3) estimated v [m/s]
    initial_mass: torch.Tensor  # (N,) true mass at episode start [kg] (DR/DV is given it)
    privileged: torch.Tensor | None = None  # (N, d) ground-truth features, if the simulator was asked for them


@dataclass
class StepOutput:
    """Result of one navigation period for the rows that were stepped."""

    reward_shaping: torch.Tensor  # (N,) dense stream
    reward_terminal: torch.Tensor  # (N,) landing bonus stream
    terminated: torch.Tensor  # (N,) bool: touchdown (z < 0) or the glideslope constraint
    truncated: torch.Tensor  # (N,) bool: time limit or divergence
    outcome: torch.Tensor  # (N,) int64 Outcome values
    success: torch.Tensor  # (N,) bool: touchdown within the landing limits
    thrust: torch.Tensor  # (N, 3) [N] thrust applied during the period
    terms: RewardTerms | None = None  # the reward term by term
    end: Termination | None = None  # the end conditions by name

    @property
    def done(self) -> torch.Tensor:
        return self.terminated | self.truncated


@dataclass
class TerminalStats:
    """Terminal statistics of finished episodes (`LanderSim.terminal_stats`)."""

    episode: torch.Tensor  # (M,) int64
    r: torch.Tensor  # (M, 3) [m]
    v: torch.Tensor  # (M, 3) [m/s]
    fuel_kg: torch.Tensor  # (M,)
    glideslope_deg: torch.Tensor  # (M,)
    time_s: torch.Tensor  # (M,)


class LanderSim:
    """N landing episodes stepped together. All randomness from `generator`.

    Every draw is made on the CPU from `generator` and then moved to `device`, so a
    seed gives the same episodes on every device."""

    act_dim = 3

    def __init__(self, spec: LanderSpec, num_episodes: int, generator: torch.Generator,
                 dtype: torch.dtype = torch.float64, device: torch.device | str | None = None,
                 privileged: str | None = None):
        """`privileged`: a name of sensors.PRIVILEGED_FEATURES that `observe` also returns
        (for a training critic or an outside agent's; None: none)."""
        self.spec = spec
        self.dtype = dtype
        self.device = torch.device(device or "cpu")
        self.generator = generator
        self.gravity = torch.tensor(spec.gravity_mps2, dtype=dtype)  # CPU: used by the draws
        self.obs_dim = spec.obs_dim
        self.observer = make_observer(spec)
        self.privileged_observer = privileged_observer(spec, privileged) if privileged else None
        if spec.asteroid is not None:
            self.target = torch.tensor(spec.asteroid.target_position_m, dtype=dtype, device=self.device)
        self.rows = self.sample_rows(num_episodes)
        # Navigation-step positions of each episode (slot = Rows.episode), for the
        # path glideslope; slots are reused by reset_rows, whose t restarts at 0.
        # Step-major (step, slot, xyz): one step's writes land in one contiguous plane, not
        # one row in each episode's own stretch of a buffer of hundreds of MB.
        self.path = (torch.zeros(self.max_steps + 1, num_episodes, 3, dtype=dtype, device=self.device)
                     if spec.stores_path else None)
        self.path_count = torch.zeros(num_episodes, dtype=torch.long, device=self.device)

    # ----- episode start -------------------------------------------------
    def sample_params(self, n: int) -> EpisodeParams:
        """Draw n episodes' parameters (gnc_meta.sim.state), in a fixed order, on the CPU."""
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
        omega, asteroid_mass = torch.zeros(n, 3, dtype=dt), torch.zeros(n, dtype=dt)
        if spec.asteroid is not None:  # drawn after everything Mars draws, so Mars streams are unchanged
            ast = spec.asteroid
            omega = ast.rotation_radps.sample(n, g, dt)
            env_accel = env_accel + ast.srp_mps2.sample(n, g, dt)
            asteroid_mass = ast.mass_kg.sample(n, g, dt)[:, 0]
        params = EpisodeParams(r0=r, v0=v, env_accel=env_accel, thrust_scale=scale, bias_r=bias_r, bias_v=bias_v,
                               omega=omega, mass0=m, asteroid_mass_kg=asteroid_mass)
        return state_mod.derive(params, spec)

    def start_rows(self, params: EpisodeParams, first_episode: int = 0) -> Rows:
        """Rows for episodes starting with `params` (moved to the simulator's device)."""
        params = dataclasses.replace(params, **{f.name: getattr(params, f.name).to(self.device)
                                                for f in dataclasses.fields(params)})
        n = params.mass0.shape[0]
        return Rows(episode=torch.arange(first_episode, first_episode + n, device=self.device),
                    state=LanderState.initial(params), params=params)

    def sample_rows(self, n: int, first_episode: int = 0) -> Rows:
        """Draw n initial conditions and per-episode parameters."""
        return self.start_rows(self.sample_params(n), first_episode)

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
            # One index for every field: a boolean mask would be converted for each of them.
            self.rows = self.rows.select((~mask).nonzero().squeeze(1))

    def __len__(self) -> int:
        return len(self.rows)

    # ----- observation ----------------------------------------------------
    def estimate(self) -> NavEstimate:
        """Navigation estimate of (r, v): the true state, biased in experiment 4."""
        st, p, mode = self.rows.state, self.rows.params, self.spec.bias.mode
        if self.spec.bias.position is None and self.spec.bias.velocity is None:
            return NavEstimate(st.r, st.v)  # no bias drawn: r + 0 |r| is r
        if mode == "per_axis":
            return NavEstimate(st.r + p.bias_r * st.r.abs(), st.v + p.bias_v * st.v.abs())
        return NavEstimate(st.r + p.bias_r * st.r.norm(dim=-1, keepdim=True),
                           st.v + p.bias_v * st.v.norm(dim=-1, keepdim=True))

    def observe(self) -> Observation:
        nav = self.estimate()
        state, params = self.rows.state, self.rows.params
        vector = self.observer(state, params, nav)
        extra = self.privileged_observer(state, params, nav) if self.privileged_observer else None
        return Observation(vector, nav.r, nav.v, params.mass0, extra)

    # ----- dynamics -------------------------------------------------------
    def thrust(self, action: torch.Tensor) -> torch.Tensor:
        spec, veh = self.spec, self.spec.vehicle
        if spec.pulsed is not None:
            return physics.pulsed_thrust(action.to(self.dtype), spec.pulsed.thrust_n, spec.pulsed.threshold)
        return physics.mars_thrust(action.to(self.dtype), self.rows.params.thrust_scale,
                                   veh.thrust_min_n, veh.thrust_max_n)

    def _integrate(self, r, v, m, thrust, mdot):
        """One RK4 step of dt with the thrust held."""
        spec, params = self.spec, self.rows.params
        dt, dry = spec.integration.dt_s, spec.vehicle.dry_mass_kg
        if spec.asteroid is None:  # Mars: constant non-thrust acceleration over the hold
            return physics.rk4_step_constant_accel(r, v, m, thrust, mdot, params.env_accel, dt, dry)
        attractive = spec.asteroid.attractive
        gm = spec.asteroid.gravitational_constant * params.asteroid_mass_kg  # (N,) [m^3/s^2]

        def accel(ri, vi):
            return physics.asteroid_accel(ri, vi, self.target, gm, params.omega, params.env_accel, attractive)

        return physics.rk4_step(r, v, m, thrust, mdot, accel, dt, dry)

    def step(self, action: torch.Tensor) -> StepOutput:
        """Hold `action` (N, 3), thrust / T_max, for one navigation period."""
        spec, rows, veh = self.spec, self.rows, self.spec.vehicle
        st = rows.state
        thrust = self.thrust(action)
        mdot = physics.mass_flow(thrust, veh.isp_s, veh.g_ref_mps2)
        r, v, m, t = st.r, st.v, st.m, st.t
        dt = spec.integration.dt_s
        if self.path is not None:
            # Rows kept stepping after their end (masked out) must not index past the buffer.
            k = self.path_count[rows.episode].clamp(max=self.max_steps)
            self.path[k, rows.episode] = r
            self.path_count[rows.episode] = k + 1
        landed = r[:, 2] < 0
        traced = torch.compiler.is_compiling()
        for _ in range(spec.integration.substeps):
            r_new, v_new, m_new = self._integrate(r, v, m, thrust, mdot)
            # Sub-stepping stops at touchdown: rows already below z = 0 keep their state.
            # (Eager, the masking is skipped while no row has touched down: most sub-steps.)
            if traced or bool(landed.any()):
                keep = landed.unsqueeze(-1)
                r = torch.where(keep, r, r_new)
                v = torch.where(keep, v, v_new)
                m = torch.where(landed, m, m_new)
                t = torch.where(landed, t, t + dt)
            else:
                r, v, m, t = r_new, v_new, m_new, t + dt
            landed = r[:, 2] < 0
        st.r, st.v, st.m, st.t = r, v, m, t

        # Rewards on the true state after the step (paper Eq. reward_func).
        rew = spec.reward
        v_targ, _ = target_velocity(r, v, rows.params.shaping_speed, spec.shaping)
        success = landed & (r.norm(dim=-1) < rew.r_lim_m) & (v.norm(dim=-1) < rew.v_lim_mps)
        if rew.glideslope_min_deg is not None:
            if traced:
                # Traced (a compiled rollout): measure every row rather than branch on the data,
                # so that the whole step stays one graph; the same values for the rows that count.
                success = success & (self._glideslope(rows.episode, r, v) > rew.glideslope_min_deg)
            elif bool(success.any()):
                touched = success.clone()
                success[touched] = self.glideslope_deg(touched) > rew.glideslope_min_deg
        gs = self._constraint_ratio(r)  # exp3's glideslope constraint (None: off)
        violated = glideslope_violated(spec, gs, landed)
        if violated is not None:
            success = success & ~violated  # the constraint ended it: not a landing
        terms = reward_terms(spec, v, v_targ, thrust, success, gs, violated)

        dist = r.norm(dim=-1)
        st.range_min = torch.minimum(st.range_min, dist)
        end = termination(spec, landed, dist, st.range_min, t, violated)
        return StepOutput(terms.shaping, terms.terminal, end.terminated, end.truncated, end.outcome, success,
                          thrust, terms, end)

    def _constraint_ratio(self, r: torch.Tensor) -> torch.Tensor | None:
        """(N,) the glideslope constraint's ratio at positions r (N, 3) after a step, as its
        measure says (GlideslopeConstraint); None where the spec has none."""
        gc = self.spec.glideslope_constraint
        if gc is None:
            return None
        if gc.measure == "cone":
            return r[:, 2] / r[:, :2].norm(dim=-1)
        return self._path_ratio(self.rows.episode, r, gc.ref_height_m)

    def terminal_stats(self, mask: torch.Tensor) -> TerminalStats:
        """Terminal statistics of the rows in `mask` (call right after `step`)."""
        index = mask.nonzero().squeeze(1)
        st, episode = self.rows.state, self.rows.episode[index]
        r, v = st.r[index], st.v[index]
        return TerminalStats(episode=episode, r=r, v=v, fuel_kg=self.rows.params.mass0[index] - st.m[index],
                             glideslope_deg=self._glideslope(episode, r, v), time_s=st.t[index])

    def glideslope_deg(self, mask: torch.Tensor) -> torch.Tensor:
        """Glideslope of the rows in `mask` at their current state (call right after
        `step`), measured as RewardSpec.glideslope says."""
        st = self.rows.state
        return self._glideslope(self.rows.episode[mask], st.r[mask], st.v[mask])

    def _glideslope(self, episode: torch.Tensor, r: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Glideslope [deg] of the episodes in slots `episode` at positions r, velocities v (N, 3)."""
        rew = self.spec.reward
        if rew.glideslope == "velocity":
            return physics.velocity_glideslope_deg(v)
        return torch.rad2deg(torch.atan(self._path_ratio(episode, r, rew.glideslope_ref_height_m)))

    def _path_ratio(self, episode: torch.Tensor, r: torch.Tensor, height: float) -> torch.Tensor:
        """The authors' path ratio gs (physics.path_ratio) of the episodes in slots `episode` at
        positions r (N, 3), from the latest stored position more than `height` away in altitude."""
        count = self.path_count[episode]
        if torch.compiler.is_compiling():  # traced: no data-dependent branch
            paths = self.path[:, episode].transpose(0, 1)  # (N, K, 3), oldest first
            return physics.path_ratio(*physics.path_reference(paths, count, r, height), r)
        # The reference is usually a few steps back: search the latest RECENT_PATH_STEPS first
        # (oldest first; before step 0 it repeats step 0), then the whole path for the rows
        # whose reference is older. The same reference as one search over the whole path.
        back = torch.arange(RECENT_PATH_STEPS - 1, -1, -1, device=self.device)
        steps = (count.unsqueeze(1) - 1 - back).clamp_min(0)  # (N, RECENT_PATH_STEPS)
        recent = self.path[steps, episode.unsqueeze(1)]  # (N, RECENT_PATH_STEPS, 3)
        ref, found = physics.path_reference(recent, torch.where(count > 0, RECENT_PATH_STEPS, 0), r, height)
        older = ~found & (count > RECENT_PATH_STEPS)
        if bool(older.any()):
            slots = episode[older]
            ref[older], found[older] = physics.path_reference(self.path[:, slots].transpose(0, 1), count[older],
                                                              r[older], height)
        return physics.path_ratio(ref, found, r)

    @property
    def max_steps(self) -> int:
        """Upper bound on navigation steps per episode."""
        it = self.spec.integration
        return math.ceil(self.spec.termination.time_limit_s / it.nav_period_s) + 1
