"""Shape models for experiment 6: checking an experiment's models before any work, and
`gnc-meta shape import` (another model, in metres, optionally resampled, with its sha256).

An imported model is written as NAME.obj in metres beside NAME.json (its source, the
source's sha256, the units found, the resampling and its own sha256); the printed
`MeshSurface(...)` is what an experiment spec (gnc_meta/experiments/) names to fly over it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnc_meta.common import io
from gnc_meta.common.errors import UserError
from gnc_meta.sim.casters import make_surface
from gnc_meta.sim.mesh import (
    FILE_TYPES,
    RADIUS_TOLERANCE,
    load_shape,
    mean_radius,
    pole_height,
    sha256_of,
)

MAX_RESAMPLED_FACETS = 5_000_000  # subdividing a whole asteroid to tiny facets would not fit in memory


def check_surfaces(spec) -> None:
    """Load (once per process) every surface an experiment's simulators cast on, so that a
    missing, corrupt, open, wrongly scaled or changed shape model is refused before a
    command writes anything."""
    for sim in (spec.sim, spec.training_sim):
        surface = getattr(sim.observation, "surface", None)
        if surface is not None:
            make_surface(surface)


@dataclass
class ImportedShape:
    path: Path
    record: dict  # what NAME.json holds

    def surface_line(self) -> str:
        r = self.record
        return (f'MeshSurface(path="{r["file"]}", sha256="{r["sha256"]}", units="m", '
                f'mean_radius_m={r["mean_radius_m"]:.1f})')


def resample(mesh, max_edge_m: float):
    """The same surface cut into facets whose edges are at most `max_edge_m` (the paper's 5 m
    facets). Splitting planar facets does not move the surface, so exact ray casts are
    unchanged; it matters only to methods that use the vertices (the authors' nearest vertex)."""
    import trimesh

    if not 0 < max_edge_m < float("inf"):
        raise UserError(f"--max-edge-m must be a positive number of metres, got {max_edge_m:g}")
    area = float(mesh.area)
    estimate = 4 * area / (np.sqrt(3) / 4 * max_edge_m**2)  # facets of that size, with margin
    if estimate > MAX_RESAMPLED_FACETS:
        raise UserError(f"--max-edge-m {max_edge_m:g} would cut the model into about {estimate:,.0f} facets "
                        f"(at most {MAX_RESAMPLED_FACETS:,}); use a larger edge")
    vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge_m)
    return trimesh.Trimesh(vertices, faces)


def import_shape(source: Path, out_dir: Path, name: str | None = None, units: str = "auto",
                 radius_m: float = 245.0, max_edge_m: float | None = None, force: bool = False) -> ImportedShape:
    """Read, check (units, watertight, pole), optionally resample, and write NAME.obj + NAME.json."""
    if units not in ("auto", "km", "m"):
        raise UserError(f"--units must be auto, km or m, got {units!r}")
    if not 0 < radius_m < float("inf"):
        raise UserError(f"--radius-m must be a positive number of metres, got {radius_m:g}")
    source = Path(source)
    name = name or source.stem
    io.check_file_name(name, "--name", ".json")  # NAME.obj and NAME.json
    dst = out_dir / f"{name}.obj"
    if dst.exists() and not force:
        raise UserError(f"{dst} exists; pass --force to replace it or --name to choose another name")
    mesh, found_units = load_shape(source, units, radius_m)
    if max_edge_m is not None:
        mesh = resample(mesh, max_edge_m)
    pole_height(np.asarray(mesh.vertices), np.asarray(mesh.faces))  # the pole must be on the surface
    text = mesh.export(file_type="obj", include_normals=False, include_texture=False, digits=6)
    data = text.encode()
    edges = mesh.edges_unique_length
    record = {
        "file": str(dst), "sha256": io.sha256(data), "units": "m",
        "source": str(source), "source_sha256": sha256_of(source), "source_units": found_units,
        "resampled_max_edge_m": max_edge_m,
        "vertices": int(len(mesh.vertices)), "facets": int(len(mesh.faces)),
        "mean_radius_m": mean_radius(mesh), "stated_radius_m": radius_m,
        "radius_tolerance": RADIUS_TOLERANCE,
        "edge_m": {"mean": float(edges.mean()), "max": float(edges.max())},
        "watertight": True,
    }
    io.ensure_dir(out_dir)
    io.atomic_write(dst, lambda p: p.write_bytes(data))
    io.write_json(dst.with_suffix(".json"), record)
    return ImportedShape(dst, record)


SUPPORTED = ", ".join(FILE_TYPES)
