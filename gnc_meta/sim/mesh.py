"""Shape-model surfaces (experiment 6): a closed triangle mesh of the asteroid that LIDAR
beams are cast on, exactly (every facet is tested; no nearest-vertex approximation).

* `MeshSurface` (gnc_meta.sim.surfaces) is the frozen spec: the shape file's path (relative to
  the project root), its sha256, its units and the mean radius it is stated to have. Specs never
  hold arrays, so a manifest or a policy contract traces the exact file.
* `load_shape` reads a file through trimesh (OBJ, PLY, STL; a PDS .tab is OBJ syntax),
  converts it to metres (km -> m, checked against the stated mean radius) and refuses a
  mesh that is not watertight: a ray could pass through a hole.
* `MeshCaster` is the `Surface` (gnc_meta.sim.surfaces) for a spec: batched ray casts with
  Intel Embree through embreex (2 to 3 million rays/s on this project's busy 2-core machine),
  or, where embreex is missing, an exact pure-torch Moller-Trumbore test of every ray against
  every facet (a few hundred rays/s there: benchmarks/bench_raycast.py), after a one-line notice.

Frame (docs/fidelity.md). The paper lands at the pole, 250 m from the centre, in the
target-centred frame r = r_a - (0, 0, 250) m of exp5, where landing is z < 0. The shape
models' +z is the spin pole and their origin the centre of mass; their surface on the +z axis
is 251.6 m (SPC v20) or 253.2 m (radar) from it. We translate the mesh along z so that
this pole point is the target (r = 0): the surface under the target is then the touchdown
plane z = 0, and the mesh's centre sits 1.6 m (3.2 m) below the point-mass gravity centre.
"""

from __future__ import annotations

import hashlib
import math
import sys
from pathlib import Path

import numpy as np
import torch

from gnc_meta.common.errors import UserError
from gnc_meta.sim.surfaces import UNIT_SCALES, MeshSurface

RADIUS_TOLERANCE = 0.25  # a model's mean radius must be within 25 % of the stated one
FILE_TYPES = {".obj": "obj", ".tab": "obj", ".ply": "ply", ".stl": "stl", ".off": "off"}
BACKENDS = ("embree", "torch", "trimesh")  # trimesh: its default intersector (needs rtree; benchmarks)
TORCH_PAIRS_PER_CHUNK = 1_000_000  # ray-facet pairs per torch chunk (24 MB per temporary)


class ShapeError(UserError, ValueError):
    """A shape model that is missing, unreadable, open, in the wrong units or not the one recorded."""


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_mesh(path: Path, file_type: str | None = None):
    """The triangle mesh in a shape file, as trimesh reads it (file units). A PDS .tab
    shape table is Wavefront-OBJ syntax, so its type is 'obj'."""
    import trimesh

    path = Path(path)
    if path.is_dir():
        raise ShapeError(f"{path} is a directory; give the shape model's file (.obj, .tab, .ply, .stl, ...)")
    if not path.is_file():
        raise ShapeError(f"shape model {path} not found; the committed models are in data/shapes/ "
                         "(data/shapes/PROVENANCE.md)")
    kind = file_type or FILE_TYPES.get(path.suffix.lower())
    if kind is None:
        raise ShapeError(f"cannot read shape model {path}: unknown file type {path.suffix!r}; "
                         f"use one of {', '.join(FILE_TYPES)}")
    try:
        mesh = trimesh.load(path, file_type=kind, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        raise ShapeError(f"cannot read shape model {path} as {kind}: {' '.join(str(exc).split())}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ShapeError(f"shape model {path} holds no triangles; is it a {kind} file?")
    if not np.isfinite(mesh.vertices).all():
        raise ShapeError(f"shape model {path} has non-finite vertex coordinates")
    return mesh


def mean_radius(mesh) -> float:
    """Mean distance of the vertices from the surface's area-weighted centroid (file units)."""
    return float(np.linalg.norm(mesh.vertices - mesh.centroid, axis=1).mean())


def unit_scale(raw_radius: float, units: str, stated_radius_m: float, path: Path) -> tuple[str, float]:
    """(units, metres per unit) for a model whose mean radius is `raw_radius` in its own
    units; 'auto' picks the unit that gives a radius closest to the stated one. A radius
    more than RADIUS_TOLERANCE away from the stated one means wrong units (or another body)."""
    if units == "auto":
        units = min(UNIT_SCALES, key=lambda u: abs(math.log(max(raw_radius * UNIT_SCALES[u], 1e-300)
                                                            / stated_radius_m)))
    radius_m = raw_radius * UNIT_SCALES[units]
    if abs(radius_m / stated_radius_m - 1) > RADIUS_TOLERANCE:
        raise ShapeError(f"shape model {path}: mean radius {radius_m:.4g} m reading it in {units}, but "
                         f"{stated_radius_m:g} m is stated: wrong units? (units km or m, or the stated radius)")
    return units, UNIT_SCALES[units]


def load_shape(path: Path, units: str = "auto", stated_radius_m: float = 245.0, file_type: str | None = None):
    """(mesh in metres about the model's own origin, the units used): read, converted and checked."""
    mesh = read_mesh(path, file_type)
    units, scale = unit_scale(mean_radius(mesh), units, stated_radius_m, Path(path))
    if not mesh.is_watertight:
        from trimesh.grouping import group_rows

        open_edges = len(group_rows(mesh.edges_sorted, require_count=1))
        raise ShapeError(f"shape model {path} is not watertight ({open_edges} open edges): a beam could "
                         "pass through a hole; close it (trimesh fill_holes) or use a closed model")
    mesh.apply_scale(scale)
    return mesh, units


def pole_height(vertices: np.ndarray, faces: np.ndarray) -> float:
    """z of the topmost surface point on the +z axis (the pole), in the vertices' frame."""
    top = float(vertices[:, 2].max()) + 1.0
    caster = MeshCaster(vertices, faces, backend="torch")
    ranges, hit = caster.cast(np.array([[0.0, 0.0, top]]), np.array([[0.0, 0.0, -1.0]]))
    if not hit[0]:
        raise ShapeError("shape model has no surface on its +z axis: its pole cannot be the target")
    return top - float(ranges[0])


def placement_height(mesh, top_clearance_m: float | None = None) -> float:
    """How far the model's origin sits below the target (so below the touchdown plane z = 0):
    the pole point's height (None, module doc), or the highest vertex's plus `top_clearance_m`
    (MeshSurface.top_clearance_m, the authors' placement)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if top_clearance_m is None:
        return pole_height(vertices, np.asarray(mesh.faces))
    return float(vertices[:, 2].max()) + top_clearance_m


def placed_vertices(mesh, top_clearance_m: float | None = None) -> np.ndarray:
    """Vertices [m] in the target-centred frame, the model lowered by its `placement_height`."""
    return np.asarray(mesh.vertices, dtype=np.float64) - np.array([0.0, 0.0, placement_height(mesh, top_clearance_m)])


_NOTICE = []


def default_backend() -> str:
    """embree where embreex is installed; else torch, after a one-line notice (once)."""
    try:
        import embreex  # noqa: F401
        return "embree"
    except ImportError:
        if not _NOTICE:
            _NOTICE.append(True)
            print("gnc-meta: embreex is not installed (pip install embreex); casting LIDAR rays with the exact "
                  "pure-torch caster, hundreds of times slower", file=sys.stderr)
        return "torch"


class MeshCaster:
    """Batched exact ray casts against a triangle mesh (a `Surface`)."""

    eager_under_compile = True  # Embree calls and data-dependent shapes: one graph break, not many

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, backend: str | None = None,
                 centre: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)  # (V, 3) [m]
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)  # (F, 3)
        self.centre = centre  # the model's own origin in the vertices' frame (the radial Doppler's r_a)
        self.backend = backend or default_backend()
        if self.backend not in BACKENDS:
            raise ValueError(f"ray-cast backend must be one of {BACKENDS}, got {self.backend!r}")
        tri = self.vertices[self.faces]  # (F, 3 corners, 3)
        self.top_z = float(self.vertices[:, 2].max())
        if self.backend == "embree":
            from embreex import mesh_construction, rtcore_scene

            self._scene = rtcore_scene.EmbreeScene()
            mesh_construction.TriangleMesh(self._scene, tri.astype(np.float32))
        elif self.backend == "torch":
            t = torch.from_numpy(tri)
            self._v0, self._e1, self._e2 = t[:, 0], t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]  # (F, 3)
            self._n = torch.linalg.cross(self._e1, self._e2)
            self._e2_x_v0 = torch.linalg.cross(self._e2, self._v0)
            self._v0_x_e1 = torch.linalg.cross(self._v0, self._e1)
            self._v0_n = (self._v0 * self._n).sum(-1)  # (F,)
        else:
            import trimesh
            from trimesh.ray.ray_triangle import RayMeshIntersector

            self._trimesh = RayMeshIntersector(trimesh.Trimesh(self.vertices, self.faces, process=False))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the first facet hit (inf on a miss) and hit flags of rays (R, 3),
        directions unit vectors."""
        origins = np.ascontiguousarray(origins, dtype=np.float64)
        directions = np.ascontiguousarray(directions, dtype=np.float64)
        if self.backend == "embree":
            return self._cast_embree(origins.astype(np.float32), directions.astype(np.float32))
        if self.backend == "torch":
            return self._cast_torch(torch.from_numpy(origins), torch.from_numpy(directions))
        ranges = np.full(len(origins), np.inf)
        locations, rays, _ = self._trimesh.intersects_location(origins, directions, multiple_hits=False)
        ranges[rays] = np.linalg.norm(locations - origins[rays], axis=1)
        return ranges, np.isfinite(ranges)

    def _cast_embree(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`cast` of contiguous float32 rays (Embree's precision)."""
        out = self._scene.run(origins, directions, output=1)
        hit = out["primID"] >= 0
        return np.where(hit, out["tfar"].astype(np.float64), np.inf), hit

    def _cast_torch(self, o: torch.Tensor, d: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Moller-Trumbore, every ray against every facet, in chunks of rays. Its dot and cross
        products are rewritten with triple-product identities as (rays, 3) @ (3, facets)
        matrix products of per-ray and per-facet vectors, so no (rays, facets, 3) array is made:
        det = e1.(d x e2) = -d.n, s.(d x e2) = e2.(o x d) - d.(e2 x v0),
        d.(s x e1) = -e1.(o x d) - d.(v0 x e1), e2.(s x e1) = o.n - v0.n, with s = o - v0."""
        ranges = torch.full((o.shape[0],), math.inf, dtype=torch.float64)
        chunk = max(1, TORCH_PAIRS_PER_CHUNK // len(self._v0))
        for start in range(0, o.shape[0], chunk):
            oc, dc = o[start:start + chunk], d[start:start + chunk]  # (R, 3)
            m = torch.linalg.cross(oc, dc)  # (R, 3)
            det = -dc @ self._n.T  # (R, F)
            inv = 1.0 / torch.where(det.abs() < 1e-12, torch.ones_like(det), det)
            u = (m @ self._e2.T - dc @ self._e2_x_v0.T) * inv
            w = (-m @ self._e1.T - dc @ self._v0_x_e1.T) * inv
            t = (oc @ self._n.T - self._v0_n) * inv
            ok = (det.abs() >= 1e-12) & (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
            ranges[start:start + chunk] = torch.where(ok, t, torch.full_like(t, math.inf)).min(-1).values
        hit = torch.isfinite(ranges)
        return ranges.numpy(), hit.numpy()

    # Eager inside a compiled rollout: gnc_meta.learning.compiled marks it so.
    def ray_cast(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`Surface.ray_cast`: origins (N, 3) [m], unit directions (N, K, 3) -> ranges (N, K) [m], hit (N, K)."""
        n, k, _ = directions.shape
        if self.backend == "embree":  # straight to Embree's float32: a training step casts only 150 rays
            as_rays = lambda t: t.detach().to("cpu", torch.float32).reshape(-1, 3).numpy()  # noqa: E731
            ranges, hit = self._cast_embree(np.repeat(as_rays(origins), k, axis=0), as_rays(directions))
        else:
            o = origins[:, None].expand(n, k, 3).reshape(-1, 3).detach().cpu().double().numpy()
            ranges, hit = self.cast(o, directions.reshape(-1, 3).detach().cpu().double().numpy())
        ranges, hit = torch.from_numpy(ranges.reshape(n, k)), torch.from_numpy(hit.reshape(n, k))
        if origins.device.type != "cpu":
            ranges, hit = ranges.to(origins.device), hit.to(origins.device)
        return ranges.to(origins.dtype), hit

    def height_above(self, points: torch.Tensor) -> torch.Tensor:
        """Height [m] of points (N, 3) above the mesh's topmost surface on their vertical
        (negative: below it); NaN where the vertical misses the mesh."""
        p = points.detach().cpu().double().numpy()
        start = np.column_stack([p[:, :2], np.full(len(p), self.top_z + 1.0)])
        ranges, hit = self.cast(start, np.tile([0.0, 0.0, -1.0], (len(p), 1)))
        height = p[:, 2] - (start[:, 2] - ranges)
        return torch.from_numpy(np.where(hit, height, np.nan)).to(points.device)


_CASTERS: dict[MeshSurface, MeshCaster] = {}


def mesh_caster(spec: MeshSurface) -> MeshCaster:
    """The caster of a spec, loaded once per process: the file must have the spec's sha256."""
    if spec not in _CASTERS:
        path = spec.resolved_path()
        if not path.is_file():
            raise ShapeError(f"shape model {spec.path} not found at {path}; the committed models are in "
                             "data/shapes/ (data/shapes/PROVENANCE.md)")
        digest = sha256_of(path)
        if digest != spec.sha256:
            raise ShapeError(f"shape model {spec.path} has sha256 {digest[:12]}..., not the {spec.sha256[:12]}... "
                             "its experiment was built for: restore the file (data/shapes/PROVENANCE.md) or "
                             "update the experiment's MeshSurface and retrain")
        mesh, _ = load_shape(path, spec.units, spec.mean_radius_m)
        below = placement_height(mesh, spec.top_clearance_m)
        _CASTERS[spec] = MeshCaster(placed_vertices(mesh, spec.top_clearance_m), np.asarray(mesh.faces),
                                    centre=(0.0, 0.0, -below))
    return _CASTERS[spec]
