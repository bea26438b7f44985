"""A bootstrap particle filter over the lander's position and velocity, fed by the altimeter
or LIDAR readings the learned policies see (gnc_meta.sim.sensors.altimeter_readings).

Batched as tensors over (episodes N, particles P); no Python loop over episodes:

* prior: Gaussian around the true initial state (FilterConfig's sigmas);
* propagation: the commanded thrust through the nominal engine model and the nominal dynamics
  (Mars: the nominal gravity; asteroid: the mean asteroid mass, no rotation, no SRP), the same
  RK4 as the simulator, with an unknown constant acceleration drawn per particle and per
  navigation period (process noise: a_env, engine failures, the asteroid's unknowns);
* measurement model: the same `altimeter_readings` on each particle's (r, v), cast on the
  experiment's own surface (exp3: the fast plane-stack model, as the truth; exp3-exact: the
  exact cast) along the lander's beam directions, which its attitude gives (known);
* Gaussian likelihood per reading; systematic resampling when the effective sample size falls
  below a fraction of P, then roughening (a small jitter of the copies).

docs/fidelity.md ("drdv-pf") says why a bootstrap filter and not a Rao-Blackwellized one.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gnc_meta.guidance.filter_config import FilterConfig, check_particles
from gnc_meta.sim import physics
from gnc_meta.sim.casters import make_surface
from gnc_meta.sim.sensors import AltimeterSpec, altimeter_readings
from gnc_meta.sim.spec import LanderSpec


@dataclass
class Particles:
    """The filter's belief for N episodes: P weighted particles each."""

    r: torch.Tensor  # (N, P, 3) [m]
    v: torch.Tensor  # (N, P, 3) [m/s]
    log_w: torch.Tensor  # (N, P) normalised log weights (logsumexp over P = 0)
    m: torch.Tensor  # (N,) [kg] the mass, integrated from the commanded thrust (deterministic)

    def select(self, index: torch.Tensor) -> "Particles":
        return Particles(self.r[index], self.v[index], self.log_w[index], self.m[index])

    @property
    def weights(self) -> torch.Tensor:
        return self.log_w.exp()


def effective_sample_size(weights: torch.Tensor) -> torch.Tensor:
    """ESS = 1 / sum w^2 per row of normalised weights (N, P) -> (N,)."""
    return 1.0 / (weights * weights).sum(-1)


def systematic_indices(weights: torch.Tensor, u0: torch.Tensor) -> torch.Tensor:
    """Systematic resampling (Kitagawa 1996) of each row of normalised weights (N, P):
    one uniform offset u0 (N, 1) in [0, 1) per row, P evenly spaced pointers (u0 + j) / P,
    and the particle whose cumulative-weight interval holds each pointer. Particle i is
    then drawn floor(P w_i) or ceil(P w_i) times. Returns (N, P) indices, sorted."""
    p = weights.shape[-1]
    cumulative = weights.cumsum(-1)
    cumulative[:, -1] = 1.0  # rounding must not leave the last pointer past the end
    pointers = (u0 + torch.arange(p, dtype=weights.dtype, device=weights.device)) / p
    return torch.searchsorted(cumulative, pointers, right=True).clamp_max(p - 1)


class ParticleFilter:
    """The filter for one experiment's simulator spec (its sensor, surface, engine, dynamics)."""

    def __init__(self, spec: LanderSpec, config: FilterConfig):
        if not isinstance(spec.observation, AltimeterSpec):
            raise TypeError("the particle filter reads altimeter beams; this spec observes "
                            f"{type(spec.observation).__name__}")
        check_particles(config.particles)
        self.spec, self.config = spec, config
        self.sensor = spec.observation
        self.surface = make_surface(self.sensor.surface)
        self.generator = torch.Generator().manual_seed(config.seed)
        ast = spec.asteroid
        if ast is not None:  # the nominal asteroid: its mean mass, no rotation, no SRP
            self.target = torch.tensor(ast.target_position_m, dtype=torch.float64)
            self.gm = ast.gravitational_constant * 0.5 * (ast.mass_kg.low[0] + ast.mass_kg.high[0])
        self.gravity = torch.tensor(spec.gravity_mps2, dtype=torch.float64)

    def _normal(self, *shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=self.generator, dtype=torch.float64)

    def initial(self, r0: torch.Tensor, v0: torch.Tensor, m0: torch.Tensor) -> Particles:
        """The prior: P particles about the true initial state r0, v0 (N, 3), equal weights."""
        cfg, n, p = self.config, r0.shape[0], self.config.particles
        r = r0[:, None] + cfg.prior_position_m * self._normal(n, p, 3)
        v = v0[:, None] + cfg.prior_velocity_mps * self._normal(n, p, 3)
        log_w = torch.full((n, p), -torch.log(torch.tensor(float(p))).item(), dtype=torch.float64)
        return Particles(r, v, log_w, m0.clone())

    def thrust(self, action: torch.Tensor) -> torch.Tensor:
        """The thrust (N, 3) [N] the nominal engine gives for `action` (no failure known)."""
        spec, veh = self.spec, self.spec.vehicle
        if spec.pulsed is not None:
            return physics.pulsed_thrust(action, spec.pulsed.thrust_n, spec.pulsed.threshold)
        return physics.mars_thrust(action, torch.ones_like(action), veh.thrust_min_n, veh.thrust_max_n)

    def propagate(self, belief: Particles, thrust: torch.Tensor) -> Particles:
        """Every particle over one navigation period with `thrust` (N, 3) held, plus a constant
        unknown acceleration drawn per particle (the process noise)."""
        spec, cfg = self.spec, self.config
        n, p = belief.log_w.shape
        veh, it = spec.vehicle, spec.integration
        # (N, P, 3) particles against (N, 1, .) thrust and mass: the particles of an episode share
        # its thrust and mass, so the mass terms are computed once per episode and broadcast
        # (the same element-wise arithmetic, so the same bits as on repeated rows).
        r, v, m = belief.r, belief.v, belief.m[:, None]
        thrust = thrust[:, None]
        mdot = physics.mass_flow(thrust, veh.isp_s, veh.g_ref_mps2)
        noise = cfg.process_accel_mps2 * self._normal(n * p, 3).view(n, p, 3)
        if spec.asteroid is None:  # Mars: constant acceleration over the hold, closed-form RK4
            accel = self.gravity + noise
            for _ in range(it.substeps):
                r, v, m = physics.rk4_step_constant_accel(r, v, m, thrust, mdot, accel, it.dt_s, veh.dry_mass_kg)
        else:
            sign = -1.0 if spec.asteroid.attractive else 1.0

            def accel(ri, vi):
                # physics.asteroid_accel without rotation: its Coriolis and centrifugal terms are
                # zeros that cost four cross products a stage (the same sums otherwise).
                r_a = ri + self.target
                return noise + sign * (self.gm * r_a / r_a.norm(dim=-1, keepdim=True) ** 3)

            for _ in range(it.substeps):
                r, v, m = physics.rk4_step(r, v, m, thrust, mdot, accel, it.dt_s, veh.dry_mass_kg)
        return Particles(r, v, belief.log_w, m[:, 0])

    def update(self, belief: Particles, readings: torch.Tensor, directions: torch.Tensor) -> Particles:
        """Weigh the particles by the Gaussian likelihood of `readings` (N, 2K) given the
        readings each particle predicts along the lander's beam `directions` (N, K, 3)."""
        cfg = self.config
        n, p = belief.log_w.shape
        k = directions.shape[1]
        predicted = altimeter_readings(self.sensor, self.surface, belief.r.reshape(n * p, 3),
                                       belief.v.reshape(n * p, 3),
                                       directions.repeat_interleave(p, dim=0)).reshape(n, p, 2 * k)
        ranges = readings[:, :k]
        sigma = torch.cat([cfg.range_sigma_m + cfg.range_sigma_fraction * ranges,
                           torch.full_like(ranges, cfg.doppler_sigma_mps)], dim=-1)  # (N, 2K)
        z = (predicted - readings[:, None]) / sigma[:, None]
        log_w = belief.log_w - 0.5 * (z * z).sum(-1)
        log_w = log_w - torch.logsumexp(log_w, dim=-1, keepdim=True)
        return Particles(belief.r, belief.v, log_w, belief.m)

    @staticmethod
    def estimate(belief: Particles) -> tuple[torch.Tensor, torch.Tensor]:
        """The weighted mean of the particles: (r_hat, v_hat) (N, 3)."""
        w = belief.weights[..., None]
        return (w * belief.r).sum(1), (w * belief.v).sum(1)

    def resample(self, belief: Particles) -> Particles:
        """Systematic resampling of the episodes whose ESS is below the threshold."""
        n, p = belief.log_w.shape
        weights = belief.weights
        low = effective_sample_size(weights) < self.config.resample_ess_fraction * p  # (N,)
        u0 = torch.rand(n, 1, generator=self.generator, dtype=torch.float64)
        if not bool(low.any()):
            return belief
        keep = torch.arange(p).expand(n, p)
        index = torch.where(low[:, None], systematic_indices(weights, u0), keep)
        gather = index[..., None].expand(n, p, 3)
        log_w = torch.where(low[:, None], torch.full_like(belief.log_w, -float(torch.log(torch.tensor(float(p))))),
                            belief.log_w)
        cfg = self.config
        r, v = belief.r.gather(1, gather), belief.v.gather(1, gather)
        return Particles(self._roughen(r, low, cfg.roughening_position_m),
                         self._roughen(v, low, cfg.roughening_velocity_mps), log_w, belief.m)

    def _roughen(self, x: torch.Tensor, rows: torch.Tensor, floor: float) -> torch.Tensor:
        """Roughening (Gordon, Salmond and Smith 1993) of the resampled `rows`: each component
        jittered by K E P^(-1/d), E its spread over the particles, d = 6 the state's dimension,
        and by at least `floor`: once the copies of one particle fill a row, E is 0, and the
        noise-free readings could never pull the cloud back (sample impoverishment)."""
        n, p, _ = x.shape
        spread = x.amax(1, keepdim=True) - x.amin(1, keepdim=True)  # (N, 1, 3)
        sigma = (self.config.roughening * spread * p ** (-1.0 / 6.0)).clamp_min(floor)
        return torch.where(rows[:, None, None], x + sigma * self._normal(n, p, 3), x)
