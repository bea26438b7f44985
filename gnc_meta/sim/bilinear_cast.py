"""The exact range model's inner loop (sim/heightfield.py, "exact"), compiled with numba: each
ray walks the DTM cells it crosses, in order, and meets the bilinear patch of each cell
analytically (along a ray the patch's height is a quadratic in the distance), so the first
crossing is found exactly, even a ridge grazed between two samples of the torch path's march.

The torch path marches every ray in samples a quarter of a posting apart and bisects the first
bracket: about 25,000 rays/s, which made a training with the exact altimeter (30 landers, 120
rays a step) spend 15 ms a step in it. This kernel is 40x faster on 40,000 rays and agrees with
the march to 1e-6 m wherever the march does not skip a crossing (tests/test_heightfield.py).
Whether numba is there is `plane_stack.available()`, for both kernels.
"""

from __future__ import annotations

import functools

import numpy as np
import torch


@functools.cache
def _kernel():
    import numba  # imported on first use (0.4 s), as in sim/plane_stack.py

    @numba.njit(cache=True, nogil=True)
    def first_crossings(o, d, t_a, t_b, flat, nx, ny, x0, y0, posting, ranges, hit):  # pragma: no cover
        for r in range(o.shape[0]):
            ta, tb = t_a[r], t_b[r]
            if not ta <= tb:
                continue
            # post coordinates along the ray: column u = ou + du t, row w = ow + dw t
            ou, du = (o[r, 0] - x0) / posting, d[r, 0] / posting
            ow, dw = (o[r, 1] - y0) / posting, d[r, 1] / posting
            oz, dz = o[r, 2], d[r, 2]
            j = min(max(int(np.floor(ou + du * ta)), 0), nx - 2)
            i = min(max(int(np.floor(ow + dw * ta)), 0), ny - 2)
            t0 = ta
            while True:
                # where the ray leaves cell (i, j) through a column or a row line
                t_u = np.inf if du == 0 else ((j + 1 if du > 0 else j) - ou) / du
                t_w = np.inf if dw == 0 else ((i + 1 if dw > 0 else i) - ow) / dw
                t1 = min(t_u, t_w, tb)
                if t1 >= t0:
                    # z(s) - H(s) = c0 + c1 s + c2 s^2 on s = t - t0 in [0, t1 - t0], with the
                    # bilinear H = e00 + p a + q b + k a b and a, b linear in s
                    base = i * nx + j
                    e00, e01, e10, e11 = flat[base], flat[base + 1], flat[base + nx], flat[base + nx + 1]
                    p, q, k = e01 - e00, e10 - e00, e00 - e01 - e10 + e11
                    a0, b0 = ou + du * t0 - j, ow + dw * t0 - i
                    c0 = oz + dz * t0 - (e00 + p * a0 + q * b0 + k * a0 * b0)
                    c1 = dz - (p * du + q * dw + k * (a0 * dw + b0 * du))
                    c2 = -k * du * dw
                    length = t1 - t0
                    s = np.inf
                    if c0 <= 0.0:
                        s = 0.0
                    elif c2 == 0.0:
                        if c1 < 0.0:
                            s = -c0 / c1
                    else:
                        disc = c1 * c1 - 4.0 * c2 * c0
                        if disc >= 0.0:
                            # the two roots without cancellation; the smallest non-negative one
                            half = -0.5 * (c1 + np.sqrt(disc) if c1 >= 0.0 else c1 - np.sqrt(disc))
                            for root in (half / c2, c0 / half if half != 0.0 else np.inf):
                                if 0.0 <= root < s:
                                    s = root
                    if s > length and c0 + c1 * length + c2 * length * length <= 0.0:
                        s = length  # a root lost to rounding at the cell's far edge
                    if s <= length:
                        ranges[r] = t0 + s
                        hit[r] = True
                        break
                if t1 >= tb:
                    break
                if t_u <= t_w:
                    j += 1 if du > 0 else -1
                else:
                    i += 1 if dw > 0 else -1
                if j < 0 or j > nx - 2 or i < 0 or i > ny - 2:
                    break
                t0 = max(t0, t1)

    return first_crossings


def first_crossings(o: torch.Tensor, d: torch.Tensor, t_a: torch.Tensor, t_b: torch.Tensor, flat: torch.Tensor,
                    nx: int, ny: int, x0: float, y0: float, posting: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance (R,) to the first crossing of the bilinear surface by rays o + t d (float64,
    DTM frame) within [t_a, t_b] (inside the map), and whether there is one (R,)."""
    ranges = np.full(o.shape[0], np.inf)
    hit = np.zeros(o.shape[0], dtype=np.bool_)
    _kernel()(*(c.contiguous().numpy() for c in (o, d, t_a, t_b, flat)), int(nx), int(ny), float(x0),
              float(y0), float(posting), ranges, hit)
    return torch.from_numpy(ranges), torch.from_numpy(hit)
