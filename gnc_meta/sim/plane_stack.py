"""The paper's plane-stack altimeter model (sim/heightfield.py, "fast") as one numba kernel:
for each beam of each lander, the plane whose height is closest to the elevation of the DTM
post under its meeting point, and the range to it.

The pure-torch path (`HeightFieldSurface.fast_detail` without the kernel) materialises
(rays, planes) arrays of post indices and errors, about 15 million elements a step for exp3's
10,000 landers x 4 beams x 381 planes, and spends its time gathering and reducing them; in a
training step (30 landers, 120 rays) its ~30 torch operators cost more than the planes. This
kernel does the whole cast in one call, streaming over the planes of each ray and keeping only
the running best. It reproduces the torch path's arithmetic (float64 geometry, float32 post
coordinates, addcmul's single rounding), so it picks the same plane (the lowest on a tie) and
gives the same ranges: tests/test_heightfield.py checks the two paths against each other.
Without numba the torch path is used.
"""

from __future__ import annotations

import functools
import importlib.util

import numpy as np
import torch

def available() -> bool:
    """numba is a dependency; a machine without it keeps the pure-torch path."""
    return importlib.util.find_spec("numba") is not None


@functools.cache
def _kernel():
    # Imported on first use: numba takes about 0.4 s to import, and only exp3 needs it.
    import numba

    # Serial on purpose: a parallel numba loop leaves its OpenMP threads spinning after each
    # call, which made torch's own element-wise ops 10x slower beside another job (measured).
    @numba.njit(cache=True, nogil=True)
    def cast(origins, offset, d, flat, nx, ny, x0, y0, posting, planes, lo, mid, step, max_range,
             ranges, hit, inside):  # pragma: no cover (compiled)
        # The whole cast of every beam of every lander in one call: a training step casts only
        # 120 rays, and the ~30 torch operators around the plane loop cost as much as the loop.
        # Each float64 operation is the torch path's, in its order, so the ranges are equal.
        post = np.empty(planes, dtype=np.int32)
        last = np.float64(planes - 1)
        lo32, step32 = np.float32(lo), np.float32(step)
        for n in range(d.shape[0]):
            ox, oy, oz = origins[n, 0] + offset[0], origins[n, 1] + offset[1], origins[n, 2] + offset[2]
            for k in range(d.shape[1]):
                dx, dy, dz = d[n, k, 0], d[n, k, 1], d[n, k, 2]
                if dz == 0.0:  # parallel to the planes: no reading
                    ranges[n, k], hit[n, k], inside[n, k] = np.inf, False, False
                    continue
                hit[n, k] = True
                t0 = (lo - oz) / dz
                dt = step / dz
                ax = (ox + t0 * dx - x0) / posting
                bx = dt * dx / posting
                ay = (oy + t0 * dy - y0) / posting
                by = dt * dy / posting
                # The meeting points move linearly with j, so all are inside iff both ends are.
                ok = True
                for a, b, size in ((ax, bx, nx), (ay, by, ny)):
                    for end in (np.rint(a), np.rint(a + last * b)):
                        ok = ok and end >= 0 and end <= size - 1
                inside[n, k] = ok
                if not ok:  # outside the map: the middle plane
                    t_best = (mid - oz) / dz
                else:
                    # float32 post coordinates and int32 indices (the torch path's), and a + b j
                    # rounded once to float32, as torch.addcmul's fused multiply-add does (a
                    # float32 product is exact in float64); rounding twice differs in 5 % of points.
                    a_x, b_x = np.float64(np.float32(ax)), np.float64(np.float32(bx))
                    a_y, b_y = np.float64(np.float32(ay)), np.float64(np.float32(by))
                    # Two passes: the post indices first (no loads, so LLVM vectorises the loop),
                    # then the gathers and the running best; 2.2x faster than one fused loop.
                    for j in range(planes):
                        ix = np.rint(np.float32(a_x + b_x * np.float64(j)))
                        iy = np.rint(np.float32(a_y + b_y * np.float64(j)))
                        post[j] = np.int32(iy * np.float32(nx) + ix)
                    best, best_err = 0, np.float32(np.inf)
                    for j in range(planes):
                        err = abs(flat[post[j]] - (lo32 + step32 * np.float32(j)))
                        if err < best_err:  # strict: the first (lowest) plane wins a tie, as argmin
                            best, best_err = j, err
                    t_best = t0 + dt * np.float64(best)
                ranges[n, k] = min(max(t_best, 0.0), max_range)

    return cast


def cast(origins: torch.Tensor, offset: tuple[float, float, float], d: torch.Tensor, flat: torch.Tensor,
         nx: int, ny: int, x0: float, y0: float, posting: float,
         planes: int, lo: float, mid: float, step: float, max_range: float
         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The plane-stack ranges (N, K) [m] of beams d (N, K, 3) from origins + offset (N, 3) (the
    DTM frame; `offset` the target's DTM-frame position), their hit flags (N, K) and whether
    every meeting point lay inside the map (N, K; False: the middle-plane fallback); float64
    geometry, `flat` the float32 elevations (sim/heightfield.py, `fast_detail`)."""
    n, k, _ = d.shape
    ranges = np.empty((n, k), dtype=np.float64)
    hit, inside = np.empty((n, k), dtype=np.bool_), np.empty((n, k), dtype=np.bool_)
    _kernel()(origins.detach().contiguous().numpy(), np.asarray(offset, dtype=np.float64),
              d.detach().contiguous().numpy(), flat.contiguous().numpy(), int(nx), int(ny), float(x0),
              float(y0), float(posting), int(planes), float(lo), float(mid), float(step), float(max_range),
              ranges, hit, inside)
    return torch.from_numpy(ranges), torch.from_numpy(hit), torch.from_numpy(inside)
