"""The paper's plane-stack altimeter model (sim/heightfield.py, "fast") as one numba kernel:
for each beam of each lander, the plane whose height is closest to the elevation of the DTM
post under its meeting point, and the range to it.

The pure-torch path (`HeightFieldSurface.fast_detail` without the kernel) materialises
(rays, planes) arrays of post indices and errors, about 15 million elements a step for exp3's
10,000 landers x 4 beams x 381 planes, and spends its time gathering and reducing them; in a
training step (30 landers, 120 rays) its ~30 torch operators cost more than the planes. This
kernel does the whole cast in one call, and of each ray's planes it scans only the blocks that
can hold the best one: a block's lower bound on its errors comes from the elevation range of the
map's tiles under its meeting points (`elevation_tiles`), and the blocks are scanned in order of
their bounds until a bound exceeds the best error found (2.2x faster than scanning all 381
planes of exp3's map, on the navigation filter's rays; the same plane, exactly). It reproduces the torch path's arithmetic (float64 geometry, float32 post
coordinates, addcmul's single rounding), so it picks the same plane (the lowest on a tie) and
gives the same ranges: tests/test_heightfield.py checks the two paths against each other.
Without numba the torch path is used.
"""

from __future__ import annotations

import functools
import importlib.util

import numpy as np
import torch

# Measured on 440,000 drdv-pf rays over exp3's map (5 m posts, 381 planes 1 m apart): blocks of
# 16, 32, 64 planes 1.5x, 2.2x, 2.4x the full scan's rays/s; tiles of 4, 8, 16 posts alike
# within the noise at 32. 32 and 8: the speed, with small scratch arrays and tile tables.
BLOCK = 32  # planes per block
TILE = 8  # posts per side of a tile of the elevation-range tables


def elevation_tiles(elevation: np.ndarray, tile: int = TILE) -> tuple[np.ndarray, np.ndarray]:
    """The least and greatest elevation (float32) of each tile x tile block of posts of a
    (ny, nx) map, the last row and column of tiles cut by the map's edge: (ny', nx') each."""
    ny, nx = elevation.shape
    padded = np.full((-(-ny // tile) * tile, -(-nx // tile) * tile), np.nan, dtype=np.float32)
    padded[:ny, :nx] = elevation
    blocks = padded.reshape(padded.shape[0] // tile, tile, padded.shape[1] // tile, tile)
    return np.nanmin(blocks, axis=(1, 3)), np.nanmax(blocks, axis=(1, 3))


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
             tile_min, tile_max, tile, ranges, hit, inside):  # pragma: no cover (compiled)
        # The whole cast of every beam of every lander in one call: a training step casts only
        # 120 rays, and the ~30 torch operators around the plane loop cost as much as the loop.
        # Each float64 operation is the torch path's, in its order, so the ranges are equal.
        last = np.float64(planes - 1)
        lo32, step32 = np.float32(lo), np.float32(step)
        blocks = (planes + BLOCK - 1) // BLOCK
        post = np.empty(BLOCK, dtype=np.int32)
        bound = np.empty(blocks, dtype=np.float32)
        end_x, end_y = np.empty(blocks + 1, dtype=np.int64), np.empty(blocks + 1, dtype=np.int64)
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
                    # Blocks of BLOCK planes, each with a lower bound on its planes' errors: the
                    # post indices move monotonically with j, so a block's posts lie in the box of
                    # its end posts, whose tiles' elevation range [mn, mx] bounds theirs; a plane
                    # at height h then errs by at least max(0, mn - h, h - mx) (float32 rounding
                    # is monotone, so the bound holds for the rounded errors too).
                    for blk in range(blocks + 1):  # the posts at each block's first plane, and the last
                        j = min(blk * BLOCK, planes - 1)
                        end_x[blk] = np.int64(np.rint(np.float32(a_x + b_x * np.float64(j))))
                        end_y[blk] = np.int64(np.rint(np.float32(a_y + b_y * np.float64(j))))
                    for blk in range(blocks):
                        x_lo, x_hi = min(end_x[blk], end_x[blk + 1]), max(end_x[blk], end_x[blk + 1])
                        y_lo, y_hi = min(end_y[blk], end_y[blk + 1]), max(end_y[blk], end_y[blk + 1])
                        mn, mx = np.float32(np.inf), np.float32(-np.inf)
                        for ty in range(y_lo // tile, y_hi // tile + 1):
                            for tx in range(x_lo // tile, x_hi // tile + 1):
                                mn, mx = min(mn, tile_min[ty, tx]), max(mx, tile_max[ty, tx])
                        h_lo = lo32 + step32 * np.float32(blk * BLOCK)
                        h_hi = lo32 + step32 * np.float32(min(planes, blk * BLOCK + BLOCK) - 1)
                        bound[blk] = max(np.float32(0.0), mn - h_hi, h_lo - mx)
                    # The blocks in order of their bounds, until a bound exceeds the best error:
                    # the lexicographic least (error, plane) of the blocks scanned is that of all
                    # planes, i.e. the full scan's choice (the first, lowest plane on a tie).
                    best, best_err = 0, np.float32(np.inf)
                    while True:
                        blk, low = -1, np.float32(np.inf)
                        for i in range(blocks):
                            if bound[i] < low:
                                blk, low = i, bound[i]
                        if blk < 0 or low > best_err:
                            break
                        bound[blk] = np.inf  # scanned
                        j0, j1 = blk * BLOCK, min(planes, blk * BLOCK + BLOCK)
                        # Two passes: the post indices first (no loads, so LLVM vectorises the loop),
                        # then the gathers and the block's best; 2.2x faster than one fused loop.
                        for j in range(j0, j1):
                            ix = np.rint(np.float32(a_x + b_x * np.float64(j)))
                            iy = np.rint(np.float32(a_y + b_y * np.float64(j)))
                            post[j - j0] = np.int32(iy * np.float32(nx) + ix)
                        block_best, block_err = j0, np.float32(np.inf)
                        for j in range(j0, j1):
                            err = abs(flat[post[j - j0]] - (lo32 + step32 * np.float32(j)))
                            if err < block_err:  # strict: the block's first plane wins a tie, as argmin
                                block_best, block_err = j, err
                        if block_err < best_err or (block_err == best_err and block_best < best):
                            best, best_err = block_best, block_err
                    t_best = t0 + dt * np.float64(best)
                ranges[n, k] = min(max(t_best, 0.0), max_range)

    return cast


def cast(origins: torch.Tensor, offset: tuple[float, float, float], d: torch.Tensor, flat: torch.Tensor,
         nx: int, ny: int, x0: float, y0: float, posting: float,
         planes: int, lo: float, mid: float, step: float, max_range: float,
         tiles: tuple[np.ndarray, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The plane-stack ranges (N, K) [m] of beams d (N, K, 3) from origins + offset (N, 3) (the
    DTM frame; `offset` the target's DTM-frame position), their hit flags (N, K) and whether
    every meeting point lay inside the map (N, K; False: the middle-plane fallback); float64
    geometry, `flat` the float32 elevations (sim/heightfield.py, `fast_detail`), `tiles` their
    `elevation_tiles`."""
    n, k, _ = d.shape
    ranges = np.empty((n, k), dtype=np.float64)
    hit, inside = np.empty((n, k), dtype=np.bool_), np.empty((n, k), dtype=np.bool_)
    _kernel()(origins.detach().contiguous().numpy(), np.asarray(offset, dtype=np.float64),
              d.detach().contiguous().numpy(), flat.contiguous().numpy(), int(nx), int(ny), float(x0),
              float(y0), float(posting), int(planes), float(lo), float(mid), float(step), float(max_range),
              tiles[0], tiles[1], TILE, ranges, hit, inside)
    return torch.from_numpy(ranges), torch.from_numpy(hit), torch.from_numpy(inside)
