"""Surfaces that answer batched ray casts (what altimeter and LIDAR beams hit).

A `Surface` is anything with

    ray_cast(origins (N, 3) [m], directions (N, K, 3) unit) -> (ranges (N, K) [m], hit (N, K) bool)

in the simulator's target-centred frame; `ranges` is inf where `hit` is False.
Surface specs are frozen data (a terrain's or mesh's path and sha256, never its
arrays), turned into a Surface by `gnc_meta.sim.casters.make_surface`. `FlatPlane` is
both: the trivial surface, used by the tests. A height field (exp3, DTM) or a mesh (exp6,
Bennu) is one more spec class here and one entry in `casters.SURFACES`.

The specs import nothing heavy (no torch): the experiment registry is built from them, and
`gnc-meta table` or `list` should not pay for torch. Their Surfaces live in
gnc_meta.sim.heightfield and gnc_meta.sim.mesh, imported when one is made.

A Surface whose ray cast should run eagerly inside a torch.compile'd rollout step (data-
dependent shapes, numba or Embree calls) says so with a class attribute
`eager_under_compile = True`; gnc_meta.learning.compiled honours it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import torch

PROJECT_ROOT = Path(__file__).resolve().parents[2]  # data/shapes/ lives here in a checkout
UNIT_SCALES = {"m": 1.0, "km": 1000.0}  # metres per file unit of a shape model


class Surface(Protocol):
    def ray_cast(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ...


@dataclass(frozen=True)
class FlatPlane:
    """The horizontal plane z = height_m."""

    height_m: float = 0.0

    def ray_cast(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        import torch

        dz = directions[..., 2]  # (N, K)
        gap = self.height_m - origins[:, None, 2]  # (N, 1): plane height above the origin
        along = gap / torch.where(dz == 0, torch.ones_like(dz), dz)
        hit = (dz != 0) & (along >= 0)
        return torch.where(hit, along, torch.full_like(along, float("inf"))), hit


@dataclass(frozen=True)
class HeightField:
    """A terrain file (path, sha256) seen through one range model."""

    path: str  # relative to the repository root, or absolute
    sha256: str  # of the file's bytes; a different file is refused
    target_m: tuple[float, float, float] = (4000.0, 4000.0, 400.0)  # target in the DTM frame (paper)
    model: str = "fast"  # "fast" (the paper's plane stack) | "exact" (ray cast)
    plane_spacing_m: float = 1.0  # REFERENCE: a plane every 1 m
    max_range_m: float = 10_000.0  # REFERENCE: ranges clipped to [0, 10 000] m
    cover_m: tuple[float, float, float, float] | None = None  # DTM-frame (x0, x1, y0, y1) the map must cover

    def __post_init__(self):
        if self.model not in ("fast", "exact"):
            raise ValueError(f"HeightField.model must be 'fast' or 'exact', got {self.model!r}")


@dataclass(frozen=True)
class MeshSurface:
    """A shape-model file as the surface beams hit, placed with its pole at the target."""

    path: str  # relative to the project root, or absolute
    sha256: str  # of the file's bytes, as committed (data/shapes/PROVENANCE.md)
    units: str = "km"  # "km" | "m" | "auto" (the one that gives a radius closest to the stated one)
    mean_radius_m: float = 245.0  # stated mean vertex radius [m] (Bennu: 244.9 m, SPC v20)
    # Where the mesh sits (gnc_meta.sim.mesh): None, its pole point on the target (the touchdown
    # plane z = 0 touches the surface there); a height, the plane that far above its highest vertex
    # (the authors' exp6: about 5 m, so that ranges never fall below it; REFERENCE).
    top_clearance_m: float | None = None

    def __post_init__(self):
        if self.units not in (*UNIT_SCALES, "auto"):
            raise ValueError(f"MeshSurface.units must be 'km', 'm' or 'auto', got {self.units!r}")
        if self.top_clearance_m is not None and not 0 <= self.top_clearance_m < float("inf"):
            raise ValueError(f"MeshSurface.top_clearance_m must be None or a finite height >= 0, "
                             f"got {self.top_clearance_m!r}")

    def resolved_path(self) -> Path:
        path = Path(self.path)
        return path if path.is_absolute() else PROJECT_ROOT / path
