"""What the lander observes, as frozen data: the specs `LanderSpec.observation` holds.

* `StateFeatures`: the paper's features from the navigation estimate, Eq. (obs)
  [v - v_targ, z, t_go] on Mars, Eq. (aobs) [v - v_targ, t_go] on the asteroid.
* `AltimeterSpec`: beams (a `BeamPattern` about a boresight that a `PointingLaw`
  gives) cast on a surface (gnc_meta.sim.surfaces); each beam returns its slant range
  and Doppler closing speed -d.v (REFERENCE, Exp3 and Exp6).

`gnc_meta.sim.observation.make_observer` turns a spec into the observation function.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from gnc_meta.sim.surfaces import FlatPlane

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class StateFeatures:
    """[v - v_targ (3), z, t_go] from the navigation estimate; without z if not `altitude`."""

    altitude: bool = True

    @property
    def dim(self) -> int:
        return 5 if self.altitude else 4


POLICY_OBSERVATION = "observation"
"""A critic input that is the policy's own observation (TrainConfig.critic_input)."""
PRIVILEGED_FEATURES: dict[str, StateFeatures] = {
    # REFERENCE (Exp6 critic): the authors' exp6 value function sees the ground-truth shaping
    # features [v - v_targ (3), t_go], exp5's observation computed from the true state.
    "shaping": StateFeatures(altitude=False),
    "shaping_altitude": StateFeatures(altitude=True),  # Mars's [v - v_targ, z, t_go]
}
"""Named sets of ground-truth features a critic may see instead of the policy's observation."""


@dataclass(frozen=True)
class BeamPattern:
    """Beam k points `off_boresight_deg[k]` from the boresight, at azimuth `azimuth_deg[k]`
    measured from the projection of the frame's +x axis (+y when the boresight is near x)."""

    off_boresight_deg: tuple[float, ...]
    azimuth_deg: tuple[float, ...]

    def __post_init__(self):
        if len(self.off_boresight_deg) != len(self.azimuth_deg) or not self.off_boresight_deg:
            raise ValueError("BeamPattern needs one azimuth per beam and at least one beam")

    @property
    def beams(self) -> int:
        return len(self.off_boresight_deg)

    def directions(self, boresight: torch.Tensor) -> torch.Tensor:
        """Unit beam directions (N, K, 3) about unit boresights (N, 3)."""
        import torch

        b = boresight
        ref = torch.zeros_like(b)
        near_x = b[:, 0].abs() > 0.9
        ref[:, 0] = (~near_x).to(b.dtype)
        ref[:, 1] = near_x.to(b.dtype)
        e1 = ref - (ref * b).sum(-1, keepdim=True) * b
        e1 = e1 / e1.norm(dim=-1, keepdim=True)
        e2 = torch.linalg.cross(b, e1)
        theta = torch.deg2rad(torch.tensor(self.off_boresight_deg, dtype=b.dtype, device=b.device))
        phi = torch.deg2rad(torch.tensor(self.azimuth_deg, dtype=b.dtype, device=b.device))
        side = phi.cos()[None, :, None] * e1[:, None] + phi.sin()[None, :, None] * e2[:, None]  # (N, K, 3)
        return theta.cos()[None, :, None] * b[:, None] + theta.sin()[None, :, None] * side


# The paper's patterns (REFERENCE): exp3 four radar beams at pi/8, no centre beam;
# exp6 a centre LIDAR beam and four at 12 deg.
RADAR_FOUR = BeamPattern((22.5,) * 4, (0.0, 90.0, 180.0, 270.0))
LIDAR_FIVE = BeamPattern((0.0,) + (12.0,) * 4, (0.0, 0.0, 90.0, 180.0, 270.0))


@dataclass(frozen=True)
class PointingLaw:
    """Where the boresight points, from the true state:
    "velocity": normalise(v_hat + offset) (exp6: offset 0; exp3, the authors: (-0.25, 0, -1));
    "target": -r_hat, towards the target; "fixed": normalise(offset) (nadir: (0, 0, -1))."""

    kind: str = "velocity"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.kind not in ("velocity", "target", "fixed"):
            raise ValueError(f"PointingLaw.kind must be 'velocity', 'target' or 'fixed', got {self.kind!r}")

    def boresight(self, r: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Unit boresights (N, 3) for positions r and velocities v (N, 3)."""
        import torch

        offset = torch.tensor(self.offset, dtype=r.dtype, device=r.device)
        if self.kind == "velocity":
            speed = v.norm(dim=-1, keepdim=True)
            # At rest the velocity has no direction: point straight down (-z) instead of NaN.
            down = torch.tensor((0.0, 0.0, -1.0), dtype=v.dtype, device=v.device)
            b = torch.where(speed > 0, v / speed.clamp_min(1e-300), down) + offset
        elif self.kind == "target":
            b = -r
        else:
            b = offset.expand_as(r)
        return b / b.norm(dim=-1, keepdim=True)


NADIR = PointingLaw("fixed", (0.0, 0.0, -1.0))


DOPPLER_MODELS = ("beam", "radial")
RADIAL_MIN_RANGE_M = 1.0  # ours: the radial reading divides by the range, kept finite at contact


@dataclass(frozen=True)
class AltimeterSpec:
    """Range + Doppler altimeter beams: observation [ranges (K), Doppler readings (K)].
    A beam that misses reads `max_range_m` and Doppler 0 (REFERENCE, Exp6).

    `doppler`: "beam", the closing speed along each beam -d.v (the paper: "the Doppler closing
    velocity associated with each beam"); "radial", the authors' exp6 reading -(r_a . v) / range_k
    with r_a the lander's position from the shape model's centre (the same r_a . v for every beam
    that hits, divided by that beam's range, floored at RADIAL_MIN_RANGE_M; REFERENCE)."""

    beams: BeamPattern = RADAR_FOUR
    pointing: PointingLaw = NADIR
    surface: FlatPlane = FlatPlane()  # exp3 / exp6: a DTM or mesh spec with its path and sha256
    max_range_m: float = 10_000.0
    doppler: str = "beam"

    def __post_init__(self):
        if self.doppler not in DOPPLER_MODELS:
            raise ValueError(f"AltimeterSpec.doppler must be one of {DOPPLER_MODELS}, got {self.doppler!r}")

    @property
    def dim(self) -> int:
        return 2 * self.beams.beams


def beam_directions(spec: AltimeterSpec, r: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Unit beam directions (N, K, 3) of a lander at r with velocity v (N, 3): its attitude."""
    return spec.beams.directions(spec.pointing.boresight(r, v))


def altimeter_readings(spec: AltimeterSpec, surface, r: torch.Tensor, v: torch.Tensor,
                       directions: torch.Tensor | None = None) -> torch.Tensor:
    """[ranges (K) [m], Doppler (K) [m/s]] (N, 2K) of beams from r with velocity v (N, 3);
    `directions` (N, K, 3): the beams' directions when they are not those of (r, v) (a
    navigation filter's particles, which share the lander's known attitude)."""
    import torch

    d = beam_directions(spec, r, v) if directions is None else directions  # (N, K, 3)
    ranges, hit = surface.ray_cast(r, d)
    ranges = torch.where(hit, ranges.clamp(max=spec.max_range_m), torch.full_like(ranges, spec.max_range_m))
    if spec.doppler == "radial":
        r_a = r - torch.as_tensor(surface.centre, dtype=r.dtype, device=r.device)  # from the model's centre
        closing = -(r_a * v).sum(-1, keepdim=True) / ranges.clamp_min(RADIAL_MIN_RANGE_M)
    else:
        closing = -(d * v[:, None]).sum(-1)
    doppler = torch.where(hit, closing, torch.zeros_like(ranges))
    return torch.cat([ranges, doppler], dim=-1)

