"""Surfaces from their specs: `make_surface(spec)` turns a frozen surface spec
(gnc_meta.sim.surfaces) into the object that casts rays on it. Apart from the specs so that
the ray casters can import their specs without a circle, and the specs stay torch-free."""

from __future__ import annotations

from typing import Callable

import torch

from gnc_meta.sim.surfaces import FlatPlane, HeightField, MeshSurface, Surface


def _height_field(spec: HeightField) -> Surface:
    from gnc_meta.sim.heightfield import surface_for

    return surface_for(spec)


def _mesh(spec: MeshSurface) -> Surface:
    from gnc_meta.sim.mesh import mesh_caster

    return mesh_caster(spec)


SURFACES: dict[type, Callable[[object], Surface]] = {FlatPlane: lambda spec: spec}
SURFACES[MeshSurface] = _mesh  # exp6: a shape model (gnc_meta.sim.mesh)
SURFACES[HeightField] = _height_field  # exp3: a DTM height field (gnc_meta.sim.heightfield)


_EAGER: set[type] = set()  # Surface classes made so far that ask for eager ray casts


def make_surface(spec) -> Surface:
    """The Surface a surface spec describes."""
    try:
        surface = SURFACES[type(spec)](spec)
    except KeyError:
        raise TypeError(f"no surface for {type(spec).__name__}; known: {[t.__name__ for t in SURFACES]}") from None
    if getattr(type(surface), "eager_under_compile", False):
        _EAGER.add(type(surface))
    return surface


def eager_surface_classes() -> list[type]:
    """The Surface classes made in this process whose ray casts run eagerly under torch.compile."""
    return sorted(_EAGER, key=lambda cls: cls.__qualname__)


def height_above_surface(observation, points: torch.Tensor) -> torch.Tensor | None:
    """Heights [m] (N,) of points (N, 3) above the surface an observation spec casts on, where
    that surface reports them (a shape model: `height_above`); None otherwise."""
    spec = getattr(observation, "surface", None)
    height_above = getattr(make_surface(spec), "height_above", None) if spec is not None else None
    return None if height_above is None else height_above(points)
