"""Surfaces that answer batched ray casts (what altimeter and LIDAR beams hit).

A `Surface` is anything with

    ray_cast(origins (N, 3) [m], directions (N, K, 3) unit) -> (ranges (N, K) [m], hit (N, K) bool)

in the simulator's target-centred frame; `ranges` is inf where `hit` is False.
Surface specs are frozen data (a terrain's or mesh's path and sha256, never its
arrays), turned into a Surface by `make_surface`. `FlatPlane` is both: the trivial
surface, used by the tests. A height field (exp3, DTM) or a mesh (exp6, Bennu) is
one more spec class and one entry in `SURFACES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import torch

from gnc_meta.sim.heightfield import HeightField, surface_for
from gnc_meta.sim.mesh import MeshSurface, mesh_caster


class Surface(Protocol):
    def ray_cast(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ...


@dataclass(frozen=True)
class FlatPlane:
    """The horizontal plane z = height_m."""

    height_m: float = 0.0

    def ray_cast(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        dz = directions[..., 2]  # (N, K)
        gap = self.height_m - origins[:, None, 2]  # (N, 1): plane height above the origin
        along = gap / torch.where(dz == 0, torch.ones_like(dz), dz)
        hit = (dz != 0) & (along >= 0)
        return torch.where(hit, along, torch.full_like(along, float("inf"))), hit


SURFACES: dict[type, Callable[[object], Surface]] = {FlatPlane: lambda spec: spec}
SURFACES[MeshSurface] = mesh_caster  # exp6: a shape model (gnc_meta.sim.mesh)
SURFACES[HeightField] = surface_for  # exp3: a DTM height field (gnc_meta.sim.heightfield)


def make_surface(spec) -> Surface:
    """The Surface a surface spec describes."""
    try:
        return SURFACES[type(spec)](spec)
    except KeyError:
        raise TypeError(f"no surface for {type(spec).__name__}; known: {[t.__name__ for t in SURFACES]}") from None


def height_above_surface(observation, points: torch.Tensor) -> torch.Tensor | None:
    """Heights [m] (N,) of points (N, 3) above the surface an observation spec casts on, where
    that surface reports them (a shape model: `height_above`); None otherwise."""
    spec = getattr(observation, "surface", None)
    height_above = getattr(make_surface(spec), "height_above", None) if spec is not None else None
    return None if height_above is None else height_above(points)
