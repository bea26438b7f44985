"""A DTM height field as a Surface (experiment 3's radar altimeters), with two range models.

The simulator's frame is target-centred; the DTM frame puts the target at `target_m`
(paper: (4000, 4000, 400) m), so a DTM position is r + target_m.

* "fast": the paper's plane-stack model (Experiment 3 text; REFERENCE, Exp3), errors
  included: horizontal planes every `plane_spacing_m` spanning the DTM's elevations;
  the beam line meets every plane; each meeting point is rounded to its nearest DTM
  post; the plane whose height is closest to that post's elevation gives the range,
  clipped to [0, max_range_m]. If a meeting point falls outside the map, the range to
  the middle plane; a beam parallel to the planes misses (10,000 m, Doppler 0). On a
  tie the lowest plane wins (numpy's and torch's argmin take the first).
* "exact": a ray cast of the bilinear surface through the posts. With numba, each ray walks
  the cells it crosses and meets each cell's patch analytically (sim/bilinear_cast.py).
  Without it, ray marching in steps of `EXACT_STEP_POSTINGS` postings (horizontally) through
  the band of elevations, then bisection of the first step that crosses the surface (a ray
  grazing a ridge by less than one step can miss it there). A ray that leaves the map
  without crossing misses.

Both are batched over every ray (no Python loop per episode or beam); rays are
processed in chunks of about CHUNK_ELEMENTS samples to bound memory.
"""

from __future__ import annotations

import functools
import math

import torch

from gnc_meta.sim import bilinear_cast, plane_stack
from gnc_meta.sim.surfaces import HeightField
from gnc_meta.sim.terrain import TerrainError, TerrainMap, read_terrain

CHUNK_ELEMENTS = 1 << 18  # ray x plane (or ray x sample) elements per chunk (~1 MB arrays)
EXACT_STEP_POSTINGS = 0.25  # exact model's marching step, in postings of horizontal travel
BISECTION_STEPS = 40


class HeightFieldSurface:
    """The Surface of a `HeightField` spec: ray_cast(origins (N, 3), directions (N, K, 3))."""

    eager_under_compile = True  # numba kernels and data-dependent shapes: one graph break, not many

    def __init__(self, spec: HeightField, terrain: TerrainMap | None = None):
        self.spec = spec
        self.terrain = terrain if terrain is not None else read_terrain(spec.path, spec.sha256)
        if spec.cover_m is not None and not self.terrain.covers(spec.cover_m):
            x0, x1, y0, y1 = self.terrain.extent_m
            raise TerrainError(
                f"terrain {spec.path} covers x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m (DTM frame), too small for "
                f"the deployment area and beam footprints x {spec.cover_m[0]:g}..{spec.cover_m[1]:g}, "
                f"y {spec.cover_m[2]:g}..{spec.cover_m[3]:g} m; import a larger map")
        e = self.terrain.elevation_m
        self.ny, self.nx = e.shape
        self.posting = self.terrain.posting_m
        self.x0, self.y0 = self.terrain.origin_m
        self.z_min, self.z_max = float(e.min()), float(e.max())
        step = spec.plane_spacing_m
        self.plane_lo = math.floor(self.z_min / step) * step
        self.planes = int(round((math.ceil(self.z_max / step) * step - self.plane_lo) / step)) + 1
        self.plane_mid = self.plane_lo + step * (self.planes - 1) / 2
        self._flat = {}  # (device, dtype) -> flat elevations
        self._tile_ranges = None  # the plane-stack kernel's (sim/plane_stack.py), on first use
        self.use_kernel = plane_stack.available()  # False: the torch paths (tests compare them with the kernels)

    def elevations(self, device, dtype=torch.float64) -> torch.Tensor:
        """The elevations as a flat (ny * nx,) tensor [m], row-major (post [i, j] at i * nx + j)."""
        key = (str(device), dtype)
        if key not in self._flat:
            self._flat[key] = torch.from_numpy(self.terrain.elevation_m.ravel()).to(device=device, dtype=dtype)
        return self._flat[key]

    # Eager inside a compiled rollout: gnc_meta.learning.compiled marks it so.
    def ray_cast(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n, k, _ = directions.shape
        if self.spec.model == "fast" and self._kernel_for(origins):
            ranges, hit, _ = self._fast_kernel(origins, directions, self.spec.target_m)
        else:
            o = (origins + torch.tensor(self.spec.target_m, dtype=origins.dtype, device=origins.device))
            o = o[:, None, :].expand(n, k, 3).reshape(-1, 3)  # (R, 3) DTM frame
            d = directions.reshape(-1, 3)
            cast = self.fast if self.spec.model == "fast" else self.exact
            ranges, hit = cast(o.to(torch.float64), d.to(torch.float64))
        return ranges.to(origins.dtype).reshape(n, k), hit.reshape(n, k)

    def _kernel_for(self, t: torch.Tensor) -> bool:
        return self.use_kernel and t.device.type == "cpu"

    # ----- the paper's plane stack -------------------------------------------
    def fast(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Ranges (R,) and hits (R,) of rays from o along unit d (R, 3), DTM frame."""
        ranges, hit, _ = self.fast_detail(o, d)
        return ranges, hit

    def _fast_kernel(self, origins: torch.Tensor, d: torch.Tensor, offset: tuple[float, float, float]):
        """`fast_detail` of beams d (N, K, 3) from origins + offset (N, 3) (the DTM frame), in one
        numba call (sim/plane_stack.py): the torch path's ranges, without its ~30 operators a call."""
        return plane_stack.cast(origins.to(torch.float64), offset, d.to(torch.float64),
                                self.elevations("cpu", torch.float32), self.nx, self.ny, self.x0, self.y0,
                                self.posting, self.planes, self.plane_lo, self.plane_mid,
                                self.spec.plane_spacing_m, self.spec.max_range_m, self._tiles())

    def _tiles(self):
        """The kernel's per-tile elevation ranges (sim/plane_stack.py), made once per surface."""
        if self._tile_ranges is None:
            flat = self.elevations("cpu", torch.float32).numpy()
            self._tile_ranges = plane_stack.elevation_tiles(flat.reshape(self.ny, self.nx))
        return self._tile_ranges

    def fast_detail(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`fast` and (R,) bool: every meeting point inside the map (False: the middle-plane fallback)."""
        if self._kernel_for(o):
            ranges, hit, inside = self._fast_kernel(o, d[:, None], (0.0, 0.0, 0.0))
            return ranges[:, 0], hit[:, 0], inside[:, 0]
        step, p = self.spec.plane_spacing_m, self.planes
        hit = d[:, 2] != 0
        dz = torch.where(hit, d[:, 2], torch.ones_like(d[:, 2]))
        # Plane j at h_j = lo + j step meets the ray at t_j = (h_j - oz) / dz, at
        # post coordinates u_j = a + j b (x, in postings), likewise v_j (y): affine in j.
        t0 = (self.plane_lo - o[:, 2]) / dz  # (R,) distance to the lowest plane
        dt = step / dz  # (R,) per plane
        ax = (o[:, 0] + t0 * d[:, 0] - self.x0) / self.posting
        bx = dt * d[:, 0] / self.posting
        ay = (o[:, 1] + t0 * d[:, 1] - self.y0) / self.posting
        by = dt * d[:, 1] / self.posting
        # The meeting points move linearly with j, so all are inside iff both ends are.
        inside = hit.clone()
        for a, b, size in ((ax, bx, self.nx), (ay, by, self.ny)):
            for end in (torch.round(a), torch.round(a + (p - 1) * b)):
                inside &= (end >= 0) & (end <= size - 1)
        t_mid = (self.plane_mid - o[:, 2]) / dz
        t_best = t_mid.clone()  # outside the map: the middle plane
        rows = torch.nonzero(inside).squeeze(-1)
        # float32 post coordinates and int32 indices: 4x faster than float64, and a
        # rounding difference would need a meeting point within 1e-4 posts of a post boundary.
        flat = self.elevations(o.device, torch.float32)
        coords = [c.to(torch.float32) for c in (ax, bx, ay, by)]
        self._best_planes_torch(coords, rows, flat, t0, dt, t_best)
        ranges = t_best.clamp(0.0, self.spec.max_range_m)
        return torch.where(hit, ranges, torch.full_like(ranges, math.inf)), hit, inside

    def _best_planes_torch(self, coords, rows, flat, t0, dt, t_best):
        """The plane-stack choice as (rays, planes) tensors, in chunks (any device)."""
        step, p = self.spec.plane_spacing_m, self.planes
        j = torch.arange(p, dtype=torch.float32, device=flat.device)
        heights = self.plane_lo + step * j  # (P,)
        per_chunk = max(1, CHUNK_ELEMENTS // p)
        for start in range(0, rows.numel(), per_chunk):
            idx = rows[start:start + per_chunk]
            cax, cbx, cay, cby = (c[idx, None] for c in coords)
            ix = torch.addcmul(cax, cbx, j).round_()  # (C, P) post column of each meeting point
            iy = torch.addcmul(cay, cby, j).round_()
            post = iy.mul_(self.nx).add_(ix).to(torch.int32)
            err = flat.index_select(0, post.view(-1)).view(post.shape).sub_(heights).abs_()
            best = err.argmin(dim=1)  # first (lowest) plane on a tie
            t_best[idx] = t0[idx] + dt[idx] * best.to(t0.dtype)

    # ----- exact ray cast of the bilinear surface ------------------------------
    def height(self, flat: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Bilinear elevation at DTM-frame (x, y) inside the map (any shape)."""
        fx = ((x - self.x0) / self.posting).clamp(0, self.nx - 1)
        fy = ((y - self.y0) / self.posting).clamp(0, self.ny - 1)
        j = fx.floor().clamp(max=self.nx - 2)
        i = fy.floor().clamp(max=self.ny - 2)
        a, b = fx - j, fy - i
        base = i.long() * self.nx + j.long()
        e00, e01 = flat.take(base), flat.take(base + 1)
        e10, e11 = flat.take(base + self.nx), flat.take(base + self.nx + 1)
        return (1 - b) * ((1 - a) * e00 + a * e01) + b * ((1 - a) * e10 + a * e11)

    def segment(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[t_a, t_b] (R,) where the ray is inside the map and within the elevation band."""
        x1, x2, y1, y2 = self.terrain.extent_m
        t_a = torch.zeros_like(o[:, 0])
        t_b = torch.full_like(o[:, 0], math.inf)
        for axis, lo, hi in ((0, x1, x2), (1, y1, y2), (2, self.z_min, self.z_max)):
            du, ou = d[:, axis], o[:, axis]
            safe = torch.where(du == 0, torch.ones_like(du), du)
            ta, tb = (lo - ou) / safe, (hi - ou) / safe
            near, far = torch.minimum(ta, tb), torch.maximum(ta, tb)
            parallel = du == 0
            outside = parallel & ((ou < lo) | (ou > hi))
            near = torch.where(parallel, torch.where(outside, torch.full_like(ou, math.inf), -math.inf), near)
            far = torch.where(parallel, torch.where(outside, torch.full_like(ou, -math.inf), math.inf), far)
            t_a, t_b = torch.maximum(t_a, near), torch.minimum(t_b, far)
        return t_a, t_b

    def exact(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        flat = self.elevations(o.device)
        t_a, t_b = self.segment(o, d)
        ranges = torch.full_like(t_a, math.inf)
        x1, x2, y1, y2 = self.terrain.extent_m
        on_map = (o[:, 0] >= x1) & (o[:, 0] <= x2) & (o[:, 1] >= y1) & (o[:, 1] <= y2)
        hit = on_map & (o[:, 2] <= self.height(flat, o[:, 0], o[:, 1]))  # starts on or under the ground: 0 m
        ranges[hit] = 0.0
        t_b = torch.where(hit, torch.full_like(t_b, -math.inf), t_b)
        live = torch.nonzero(t_a <= t_b).squeeze(-1)
        if live.numel() == 0:
            return ranges, hit
        if self.use_kernel and o.device.type == "cpu":  # cell by cell, analytic: 40x faster (sim/bilinear_cast.py)
            r_live, hit_live = bilinear_cast.first_crossings(o[live], d[live], t_a[live], t_b[live], flat,
                                                             self.nx, self.ny, self.x0, self.y0, self.posting)
            ranges[live] = r_live.to(ranges.dtype)
            hit[live] = hit_live
            return ranges, hit
        horizontal = d[live, :2].norm(dim=-1)
        samples = ((t_b[live] - t_a[live]) * horizontal / (EXACT_STEP_POSTINGS * self.posting)).ceil()
        samples = samples.clamp(min=1).long() + 1  # at least both ends
        order = torch.argsort(samples)  # similar lengths share a chunk
        live, samples = live[order], samples[order]
        start = 0
        while start < live.numel():
            count = max(1, CHUNK_ELEMENTS // int(samples[start]))
            while count > 1 and count * int(samples[min(start + count, live.numel()) - 1]) > 2 * CHUNK_ELEMENTS:
                count //= 2
            chunk = slice(start, start + count)
            width = int(samples[chunk].max())
            self._march(o[live[chunk]], d[live[chunk]], t_a[live[chunk]], t_b[live[chunk]], samples[chunk],
                        width, flat, ranges, hit, live[chunk])
            start += count
        return ranges, hit

    def _march(self, o, d, t_a, t_b, samples, width, flat, ranges, hit, idx):
        """March the rays idx (C,) in `width` samples, then bisect the first crossing."""
        s = torch.arange(width, dtype=o.dtype, device=o.device)
        frac = (s[None, :] / (samples[:, None] - 1).to(o.dtype)).clamp(max=1.0)  # (C, S)
        t = t_a[:, None] + (t_b - t_a)[:, None] * frac
        p = o[:, None, :] + t[..., None] * d[:, None, :]  # (C, S, 3)
        below = p[..., 2] <= self.height(flat, p[..., 0], p[..., 1])  # (C, S)
        crossed = below.any(dim=1)
        first = below.to(torch.int8).argmax(dim=1)  # first sample on or under the surface
        rows = torch.nonzero(crossed).squeeze(-1)
        k = first[rows]
        t_hi = t[rows, k]
        t_lo = torch.where(k > 0, t[rows, (k - 1).clamp(min=0)], t_hi)  # k = 0: starts on or under
        o, d = o[rows], d[rows]
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (t_lo + t_hi)
            q = o + mid[:, None] * d
            under = q[:, 2] <= self.height(flat, q[:, 0], q[:, 1])
            t_hi = torch.where(under, mid, t_hi)
            t_lo = torch.where(under, t_lo, mid)
        ranges[idx[rows]] = t_hi
        hit[idx[rows]] = True


@functools.lru_cache(maxsize=4)
def surface_for(spec: HeightField) -> HeightFieldSurface:
    """One surface per spec and process: the terrain is read and checked once."""
    return HeightFieldSurface(spec)
