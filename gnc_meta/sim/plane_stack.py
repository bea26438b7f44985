"""The inner loop of the paper's plane-stack altimeter model (sim/heightfield.py, "fast"),
compiled with numba: for each ray, the plane whose height is closest to the elevation of
the DTM post under its meeting point.

The pure-torch path materialises (rays, planes) arrays of post indices and errors, about
15 million elements a step for exp3's 10,000 landers x 4 beams x 381 planes, and spends
its time gathering and reducing them. This kernel streams over the planes of each ray
instead and keeps only the running best. It reproduces the torch path's float32 arithmetic
(including addcmul's single rounding), so it picks the same plane (the lowest on a tie):
tests/test_heightfield.py checks the two paths against each other, and a whole 10,000-episode
exp3 evaluation gives the same numbers. Without numba the torch path is used.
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
    def best_planes(ax, bx, ay, by, flat, nx, planes, lo, step, out):  # pragma: no cover (compiled)
        # Two passes per ray: the post indices first (no loads, so LLVM vectorises the loop),
        # then the gathers and the running best. 2.2x faster than one fused loop (measured on
        # 570,000 rays of an exp3 evaluation), with the same arithmetic.
        post = np.empty(planes, dtype=np.int32)
        for r in range(ax.shape[0]):
            a_x, b_x = np.float64(ax[r]), np.float64(bx[r])
            a_y, b_y = np.float64(ay[r]), np.float64(by[r])
            for j in range(planes):
                # a + b j rounded once to float32, as torch.addcmul's fused multiply-add does (a
                # float32 product is exact in float64); rounding twice differs in 5 % of points.
                ix = np.rint(np.float32(a_x + b_x * np.float64(j)))
                iy = np.rint(np.float32(a_y + b_y * np.float64(j)))
                post[j] = np.int32(iy * np.float32(nx) + ix)
            best, best_err = 0, np.float32(np.inf)
            for j in range(planes):
                err = abs(flat[post[j]] - (lo + step * np.float32(j)))
                if err < best_err:  # strict: the first (lowest) plane wins a tie, as argmin
                    best, best_err = j, err
            out[r] = best

    return best_planes


def best_planes(ax: torch.Tensor, bx: torch.Tensor, ay: torch.Tensor, by: torch.Tensor, flat: torch.Tensor,
                nx: int, planes: int, lo: float, step: float) -> torch.Tensor:
    """Index (R,) of the best plane of each ray, from the float32 post coordinates
    a + j b of its meeting points (R,) and the flat float32 elevations; every meeting
    point must lie inside the map."""
    out = np.empty(ax.shape[0], dtype=np.int64)
    _kernel()(*(c.contiguous().numpy() for c in (ax, bx, ay, by, flat)), int(nx), int(planes),
                 np.float32(lo), np.float32(step), out)
    return torch.from_numpy(out)
