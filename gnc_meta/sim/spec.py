"""Parameters of the lander simulator, as frozen dataclasses.

Every number from the paper is written once, in the defaults below, with the
table or equation it comes from. An experiment is a `LanderSpec` built by
replacing some of these defaults (see `gnc_meta/experiments/`). Where the paper
is silent or disagrees with the authors' implementation the choice is a field
and is listed in docs/fidelity.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from gnc_meta.common import io
from gnc_meta.common.errors import UserError
from gnc_meta.sim.sensors import AltimeterSpec, StateFeatures

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class UniformBox:
    """Independent uniform draw per component: low[i] <= x[i] <= high[i]."""

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self):
        if len(self.low) != len(self.high):
            raise ValueError("UniformBox low and high need the same length")
        if any(lo > hi for lo, hi in zip(self.low, self.high)):
            raise ValueError(f"UniformBox needs low <= high, got {self.low} > {self.high}")

    @property
    def dim(self) -> int:
        return len(self.low)

    def sample(self, n: int, generator: torch.Generator, dtype: torch.dtype | None = None) -> torch.Tensor:
        """(n, dim) draws, from `generator` only (never the global RNG); float64 unless `dtype`."""
        import torch  # here, not at the top: the experiment registry is built without torch

        dtype = torch.float64 if dtype is None else dtype
        low = torch.tensor(self.low, dtype=dtype)
        high = torch.tensor(self.high, dtype=dtype)
        u = torch.rand(n, self.dim, generator=generator, dtype=dtype)
        return low + (high - low) * u


def box(*pairs: tuple[float, float]) -> UniformBox:
    """box((lo, hi), (lo, hi), ...) -> UniformBox."""
    return UniformBox(tuple(float(p[0]) for p in pairs), tuple(float(p[1]) for p in pairs))


@dataclass(frozen=True)
class VehicleSpec:
    """Lander propulsion and mass (paper, Mars 'Dynamics Model')."""

    thrust_min_n: float = 2000.0  # [N] paper: thrust in [2000 N, 15000 N]
    thrust_max_n: float = 15000.0  # [N]
    isp_s: float = 225.0  # [s] paper; the authors' code used 210 s
    g_ref_mps2: float = 9.8  # [m/s^2] paper, Eq. (EQOM1c)
    dry_mass_kg: float = 200.0  # [kg] REFERENCE: mass floored at the dry mass
    nominal_wet_mass_kg: float = 2000.0  # [kg] paper


@dataclass(frozen=True)
class InitialConditions:
    """Paper Table 'Mars Lander Initial Conditions for Optimization': per-axis uniform r, v, m."""

    position_m: UniformBox = box((0, 2000), (-1000, 1000), (2300, 2400))
    velocity_mps: UniformBox = box((-70, -10), (-30, 30), (-90, -70))
    mass_kg: UniformBox = box((1800, 2200))

    def sample(self, n: int, generator: torch.Generator, dtype: torch.dtype | None = None):
        """(r (n, 3), v (n, 3), m (n,)), drawn in this order."""
        r = self.position_m.sample(n, generator, dtype)
        v = self.velocity_mps.sample(n, generator, dtype)
        m = self.mass_kg.sample(n, generator, dtype)[:, 0]
        return r, v, m


@dataclass(frozen=True)
class SphericalInitialConditions:
    """Paper Table 'Asteroid Lander Initial Conditions' (target-centred frame).

    r = d (sin th cos ph, sin th sin ph, cos th). The velocity points along the
    line of sight to the target (-r/|r|) turned by the heading error psi towards
    a direction perpendicular to it, chosen uniformly around the line of sight
    (the paper does not say which way; this makes every direction equally likely)."""

    distance_m: tuple[float, float] = (900.0, 1100.0)
    polar_deg: tuple[float, float] = (0.0, 45.0)
    azimuth_deg: tuple[float, float] = (-180.0, 180.0)
    heading_error_deg: tuple[float, float] = (-45.0, 45.0)
    speed_mps: tuple[float, float] = (0.05, 0.10)  # 5 to 10 cm/s
    mass_kg: tuple[float, float] = (450.0, 500.0)

    def sample(self, n: int, generator: torch.Generator, dtype: torch.dtype | None = None):
        import torch

        u = box(self.distance_m, self.polar_deg, self.azimuth_deg, self.heading_error_deg,
                self.speed_mps, self.mass_kg, (0.0, 360.0)).sample(n, generator, dtype)
        d, th, ph, psi = u[:, 0], torch.deg2rad(u[:, 1]), torch.deg2rad(u[:, 2]), torch.deg2rad(u[:, 3])
        speed, m, around = u[:, 4], u[:, 5], torch.deg2rad(u[:, 6])
        los = -torch.stack([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()], -1)  # unit, towards target
        # Orthonormal pair perpendicular to the line of sight.
        e1 = torch.stack([th.cos() * ph.cos(), th.cos() * ph.sin(), -th.sin()], -1)
        e2 = torch.linalg.cross(los, e1)
        side = around.cos().unsqueeze(-1) * e1 + around.sin().unsqueeze(-1) * e2
        direction = psi.cos().unsqueeze(-1) * los + psi.sin().unsqueeze(-1) * side
        return -los * d.unsqueeze(-1), direction * speed.unsqueeze(-1), m


@dataclass(frozen=True)
class AsteroidSpec:
    """Asteroid dynamics, paper Eq. (EQOM2b) and Table 'Asteroid Environmental Parameters'.

    dv/dt = T/m + a_SRP - G M r_a / |r_a|^3 + 2 v x w + (w x r_a) x w, with
    r_a = r + target_position_m the position from the asteroid's centre."""

    target_position_m: tuple[float, float, float] = (0.0, 0.0, 250.0)  # target on the pole
    rotation_radps: UniformBox = box((-1e-3, 1e-3), (-1e-3, 1e-3), (-1e-3, 1e-3))
    srp_mps2: UniformBox = box((-1e-6, 1e-6), (-1e-6, 1e-6), (-1e-6, 1e-6))
    mass_kg: UniformBox = box((2e10, 20e10))
    gravitational_constant: float = 6.674e-11  # [m^3 / (kg s^2)]
    attractive: bool = True  # paper; the authors' code had the sign flipped (repulsive)


@dataclass(frozen=True)
class PulsedThrust:
    """Asteroid thrusters (REFERENCE): action clipped per axis to [-1, 1], binned to
    {-1, 0, +1} with thresholds +-1/3, times `thrust_n` per axis."""

    thrust_n: float = 2.0  # [N] per axis (paper)
    threshold: float = 1.0 / 3.0


@dataclass(frozen=True)
class EngineFailure:
    """Experiment 1: with `probability` per episode, from t = 0, the x or the y
    thrust component (50/50) is divided by `lateral_factor` and z by
    `vertical_factor`; the result is clipped to the thrust range again."""

    probability: float = 0.0
    lateral_factor: float = 2.5  # paper tables use 2.5 (training in the paper: 2)
    vertical_factor: float = 1.5


@dataclass(frozen=True)
class EstimateBias:
    """Experiment 4: observed o_r = r + p_r |r|, o_v = v + p_v |v|.

    The paper's formula is ambiguous about |.|; we follow the authors'
    implementation: p_r, p_v drawn per episode and per axis, and |r| the
    element-wise absolute value (`mode="per_axis"`). `mode="norm"` uses one
    scalar p per episode times the vector norm instead.
    """

    position: UniformBox | None = None
    velocity: UniformBox | None = None
    mode: str = "per_axis"  # "per_axis" | "norm"

    def __post_init__(self):
        if self.mode not in ("per_axis", "norm"):
            raise ValueError(f"EstimateBias.mode must be 'per_axis' or 'norm', got {self.mode!r}")


@dataclass(frozen=True)
class ShapingField:
    """Target velocity field, paper Eqs. (vtarg1a-e); tau from Table 'Hyperparameter Settings'."""

    tau1_s: float = 20.0
    tau2_s: float = 100.0
    aim_altitude_m: float = 15.0  # aim 15 m above the target
    v_aim_high_mps: float = -2.0  # z-velocity aimed for above 15 m
    v_aim_low_mps: float = -1.0  # below 15 m
    piecewise: bool = True  # False: the asteroid's single-piece field
    v0_mps: float | None = None  # None: |v| at episode start (paper's Mars choice)


@dataclass(frozen=True)
class RewardSpec:
    """Paper Eq. (reward_func) with Table 'Hyperparameter Settings'.

    `effort_scale_n` is the thrust penalty's unit: the paper does not give it;
    the authors divide |T| by T_max (None means: use the vehicle's T_max).
    """

    alpha: float = -0.01  # velocity-tracking weight
    beta: float = -0.05  # control-effort weight, on |T| / effort_scale_n
    bias: float = 0.01  # the paper's gamma: constant per-step reward
    bonus: float = 10.0  # the paper's eta
    r_lim_m: float = 5.0
    v_lim_mps: float = 2.0
    glideslope_min_deg: float | None = 79.0  # None: no glideslope condition (the authors: atan 5.0 = 78.69)
    effort_scale_n: float | None = None
    # How the glideslope is measured (the paper does not say; docs/fidelity.md):
    # "path": the authors' path angle from the latest navigation-step position more than
    # glideslope_ref_height_m above or below the touchdown; "velocity": atan(|v_z| / |v_xy|).
    glideslope: str = "path"
    glideslope_ref_height_m: float = 2.0

    def __post_init__(self):
        if self.glideslope not in ("path", "velocity"):
            raise ValueError(f"RewardSpec.glideslope must be 'path' or 'velocity', got {self.glideslope!r}")


GLIDESLOPE_MEASURES = ("path", "cone")
REWARD_STREAMS = ("shaping", "terminal")


@dataclass(frozen=True)
class GlideslopeConstraint:
    """The authors' exp3 glideslope constraint (REFERENCE, Exp3; the paper does not mention it).

    measure "path" (theirs): after every navigation step the path ratio
    gs = |z_ref - z| / |xy_ref - xy|, r_ref the latest earlier navigation-step position more than
    ref_height_m away in altitude (gs = 100 when there is none), the landing bonus's measure.
    Every step with gs < min_ratio + margin costs -exp(-max(0, gs - min_ratio) / tau); gs < min_ratio
    ends the episode (terminated, touchdown included) with `penalty`. Both go to `stream`.
    measure "cone" (our earlier reading, CONE_READING): the position ratio z / |r_xy| about the
    target, checked above the target plane only."""

    measure: str = "path"
    min_ratio: float = 0.5  # REFERENCE: limit 0.5 (flight-path angle atan 0.5 = 26.6 deg)
    margin: float | None = 0.1  # REFERENCE: margin 0.1; None: no dense term
    tau: float = 0.05  # REFERENCE: tau 0.05
    penalty: float = -50.0  # REFERENCE: -50
    ref_height_m: float = 2.0  # REFERENCE: the reference is more than 2 m away in altitude
    stream: str = "shaping"  # REFERENCE: both terms in the shaping stream (discount 0.95)

    def __post_init__(self):
        if self.measure not in GLIDESLOPE_MEASURES:
            raise ValueError(f"GlideslopeConstraint.measure must be one of {GLIDESLOPE_MEASURES}, got {self.measure!r}")
        if self.stream not in REWARD_STREAMS:
            raise ValueError(f"GlideslopeConstraint.stream must be one of {REWARD_STREAMS}, got {self.stream!r}")


# Our reading before issue 33 (docs/fidelity.md): a position cone, no dense term, the -50 in the
# terminal stream. Kept so that the rows trained under it can still be named and re-run.
CONE_READING = GlideslopeConstraint(measure="cone", margin=None, stream="terminal")


@dataclass(frozen=True)
class TerminationSpec:
    """REFERENCE: truncate at t > 100 s or when the range grows 500 m over its running minimum."""

    time_limit_s: float = 100.0
    divergence_m: float = 500.0


@dataclass(frozen=True)
class IntegrationSpec:
    """RK4 step and navigation (action hold) period (paper, Mars 'Dynamics Model')."""

    dt_s: float = 0.05
    nav_period_s: float = 0.2

    @property
    def substeps(self) -> int:
        n = round(self.nav_period_s / self.dt_s)
        if abs(n * self.dt_s - self.nav_period_s) > 1e-9:
            raise ValueError("nav_period_s must be a whole number of dt_s")
        return n


@dataclass(frozen=True)
class LanderSpec:
    """Everything that defines one simulated landing problem."""

    gravity_mps2: tuple[float, float, float] = (0.0, 0.0, -3.7114)  # paper, Mars g
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    initial: InitialConditions | SphericalInitialConditions = field(default_factory=InitialConditions)
    asteroid: AsteroidSpec | None = None  # None: Mars (uniform gravity); else asteroid dynamics
    pulsed: PulsedThrust | None = None  # None: norm-clipped throttleable engine (Mars)
    # What the policy observes (gnc_meta.sim.sensors); Mars [v - v_targ, z, t_go], asteroid without z.
    observation: StateFeatures | AltimeterSpec = field(default_factory=StateFeatures)
    # a_env of Eq. (EQOM1b): per episode, per axis (paper: U(-0.2, 0.2) m/s^2)
    disturbance_mps2: UniformBox = box((-0.2, 0.2), (-0.2, 0.2), (-0.2, 0.2))
    # Beyond the paper's tables: gravity's z drawn per episode (None: fixed gravity_mps2).
    gravity_z_mps2: UniformBox | None = None
    engine_failure: EngineFailure = field(default_factory=EngineFailure)
    bias: EstimateBias = field(default_factory=EstimateBias)
    shaping: ShapingField = field(default_factory=ShapingField)
    reward: RewardSpec = field(default_factory=RewardSpec)
    glideslope_constraint: GlideslopeConstraint | None = None  # exp3 (the authors'); None: off
    termination: TerminationSpec = field(default_factory=TerminationSpec)
    integration: IntegrationSpec = field(default_factory=IntegrationSpec)

    @property
    def effort_scale_n(self) -> float:
        return self.reward.effort_scale_n or self.vehicle.thrust_max_n

    @property
    def obs_dim(self) -> int:
        return self.observation.dim

    @property
    def stores_path(self) -> bool:
        """Whether the simulator keeps each episode's navigation-step positions: the path
        glideslope of the landing bonus or of the constraint needs them."""
        gc = self.glideslope_constraint
        return self.reward.glideslope == "path" or (gc is not None and gc.measure == "path")

    @property
    def action_scale_n(self) -> float:
        """Thrust that an action of 1 commands: T_max, or the pulse thrust per axis."""
        return self.pulsed.thrust_n if self.pulsed else self.vehicle.thrust_max_n


def upgrade_spec_json(sim: dict) -> dict:
    """A LanderSpec as JSON (`io.to_jsonable`) from before `observation` replaced the
    `observe_altitude` flag, or before the glideslope constraint, its measure or the bonus's
    glideslope measure, in today's fields (so older checkpoints still match)."""
    sim = dict(sim)
    sim.setdefault("glideslope_constraint", None)
    if isinstance(sim["glideslope_constraint"], dict) and "measure" not in sim["glideslope_constraint"]:
        # before issue 33 the constraint was the position cone (CONE_READING)
        sim["glideslope_constraint"] = {**dataclasses.asdict(CONE_READING), **sim["glideslope_constraint"]}
    if isinstance(sim.get("reward"), dict):  # before `glideslope`: the bonus tested the velocity angle
        sim["reward"] = {"glideslope": "velocity", "glideslope_ref_height_m": 2.0, **sim["reward"]}
    if "observe_altitude" in sim:
        sim["observation"] = {"altitude": sim.pop("observe_altitude")}
    if isinstance(sim.get("observation"), dict):
        sim["observation"] = upgrade_observation_json(sim["observation"])
    return sim


def upgrade_observation_json(observation: dict) -> dict:
    """An observation spec as JSON from before the altimeter's `doppler` model and the shape
    model's `top_clearance_m`, in today's fields: it read -d.v over a mesh whose pole point is the target."""
    observation = dict(observation)
    if "beams" in observation:  # an AltimeterSpec
        observation.setdefault("doppler", "beam")
        surface = observation.get("surface")
        if isinstance(surface, dict) and "mean_radius_m" in surface:  # a MeshSurface
            observation["surface"] = {**surface, "top_clearance_m": surface.get("top_clearance_m")}
    return observation


# ----- memory of a test batch (torch-free: reproduce checks it before Ray starts) -----

# Memory of one test episode, measured (peak RSS over 20,000 to 200,000 episodes): about
# 2.2 kB of state and results, plus the stored path of the path-angle glideslope.
BASE_BYTES_PER_EPISODE = 4_000
PATH_BYTES_PER_STEP = 3 * 8  # one float64 position per navigation step


class TooManyEpisodes(UserError, MemoryError):
    pass


def bytes_per_episode(spec: LanderSpec) -> int:
    if not spec.stores_path:
        return BASE_BYTES_PER_EPISODE
    steps = math.ceil(spec.termination.time_limit_s / spec.integration.nav_period_s) + 2  # as LanderSim.path
    return BASE_BYTES_PER_EPISODE + PATH_BYTES_PER_STEP * steps


def check_memory(spec: LanderSpec, episodes: int) -> None:
    """Refuse a batch that cannot fit in memory, before allocating anything."""
    io.check_memory(episodes, bytes_per_episode(spec), "test episodes", "use at most about {most:,} episodes",
                    TooManyEpisodes)
