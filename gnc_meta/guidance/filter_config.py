"""The parameters of the navigation particle filter that the `drdv-pf` row flies DR/DV on
(gnc_meta.guidance.particle_filter), as frozen data, with every number's reason.

Apart from the filter itself so that the registry and the command line, which check a
particle count before any work, import no torch. docs/fidelity.md ("drdv-pf") discusses each
choice.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from gnc_meta.common.errors import UserError

DEFAULT_PARTICLES = 64  # per episode; the default (tests/test_navigation_filter.py measures others)
MAX_PARTICLE_ROWS = 4_000_000  # episodes x particles held at once: (r, v, weights, readings) ~ 1 GB in float64


class BadParticleCount(UserError, ValueError):
    pass


def check_particles(particles, episodes: int = 1) -> None:
    """Refuse (one line) a particle count that is not a positive integer, or that with
    `episodes` episodes would hold more than MAX_PARTICLE_ROWS particles at once."""
    if isinstance(particles, bool) or not isinstance(particles, int) or particles < 1:
        raise BadParticleCount(f"the particle count must be a positive integer, got {particles!r}")
    if particles * episodes > MAX_PARTICLE_ROWS:
        raise BadParticleCount(f"{particles:,} particles x {episodes:,} episodes = {particles * episodes:,} particles "
                               f"at once is more than {MAX_PARTICLE_ROWS:,} (about 1 GB); use at most "
                               f"{max(MAX_PARTICLE_ROWS // episodes, 1):,} particles or fewer episodes")


@dataclass(frozen=True)
class FilterConfig:
    """A bootstrap particle filter over (r, v): prior, process noise, likelihood, resampling.

    Sigmas are per axis (one standard deviation). The readings are noise-free in the simulator,
    so the likelihood's sigmas are the filter's tolerance (they keep a finite particle cloud
    alive), not a sensor model."""

    particles: int = DEFAULT_PARTICLES
    # Prior: Gaussian around the true initial state. Mars: a powered-descent start known to about
    # 100 m and 1 m/s per axis (inertial navigation after entry; our choice, the authors' 2014
    # RBPF started within this order); the asteroid: 10 m and 1 cm/s (optical navigation).
    prior_position_m: float = 100.0
    prior_velocity_mps: float = 1.0
    # Process noise: white acceleration per axis over a navigation period, for the dynamics the
    # filter does not know (Mars: a_env U(-0.2, 0.2) per axis, sigma 0.115 m/s^2, inflated x2
    # because it is a constant bias, not white; engine failures are not modelled).
    process_accel_mps2: float = 0.25
    # Likelihood: Gaussian per reading; range sigma = floor + fraction of the range.
    range_sigma_m: float = 5.0
    range_sigma_fraction: float = 0.01
    doppler_sigma_mps: float = 0.25
    resample_ess_fraction: float = 0.5  # systematic resampling when ESS < this x particles
    roughening: float = 0.2  # K of Gordon et al. (1993), who found 0.2 a good value
    # Floors of the roughening jitter (ours): a fraction of what the readings resolve (range and
    # Doppler sigmas), so the cloud keeps a width that the likelihood can still tell apart.
    roughening_position_m: float = 2.0
    roughening_velocity_mps: float = 0.1
    seed: int = 0  # the filter's own generator (prior, process noise, resampling)

    def __post_init__(self):
        check_particles(self.particles)


# Asteroid (exp6): speeds of 5 to 10 cm/s and accelerations of ~1e-5 m/s^2. The process noise
# covers the unknown asteroid mass (GM 1.3 to 13 m^3/s^2: gravity up to ~1e-4 m/s^2 near the
# surface), rotation (|w| <= 1.7e-5 rad/s: Coriolis ~3e-6 m/s^2) and SRP (1e-6).
ASTEROID_FILTER = FilterConfig(prior_position_m=10.0, prior_velocity_mps=0.01, process_accel_mps2=5e-5,
                               range_sigma_m=1.0, range_sigma_fraction=0.01, doppler_sigma_mps=0.002,
                               roughening_position_m=0.5, roughening_velocity_mps=0.001)
MARS_FILTER = FilterConfig()


def filter_for(asteroid: bool, particles: int | None = None) -> FilterConfig:
    """The filter of a Mars or an asteroid experiment, with `particles` if given."""
    config = ASTEROID_FILTER if asteroid else MARS_FILTER
    return config if particles is None else replace(config, particles=particles)
