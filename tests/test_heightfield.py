"""The DTM height-field surface (experiment 3): the exact ray cast against analytic cases,
the paper's fast plane-stack model against the exact one, and their batching."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from gnc_meta.sim import plane_stack
from gnc_meta.sim.heightfield import HeightFieldSurface
from gnc_meta.sim.surfaces import HeightField
from gnc_meta.sim.sensors import RADAR_FOUR, AltimeterSpec, PointingLaw, altimeter_readings
from gnc_meta.sim.terrain import TerrainMap

F64 = torch.float64
POSTING = 5.0


# the exact model's two paths: the numba kernel (the default) and the torch march
EXACT_PATHS = [pytest.param(True, id="kernel", marks=pytest.mark.skipif(not plane_stack.available(),
                                                                         reason="numba is not installed")),
               pytest.param(False, id="march")]


def surface(elevation, model="exact", target=(0.0, 0.0, 0.0), posting=POSTING, use_kernel=True):
    terrain = TerrainMap(np.asarray(elevation, np.float32), posting, (0.0, 0.0), "test")
    s = HeightFieldSurface(HeightField("unused.npz", "0" * 64, target_m=target, model=model), terrain=terrain)
    s.use_kernel = s.use_kernel and use_kernel
    return s


def hills(seed=3):
    """Random Gaussian hills with 2 m noise on the 1 km test grid (rough: ties, grazes)."""
    X, Y = grid()
    rng = np.random.default_rng(seed)
    z = sum(rng.uniform(20, 80) * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * rng.uniform(40, 150) ** 2))
            for cx, cy in rng.uniform(0, 1000, (12, 2)))
    return np.round(z + rng.normal(0, 2, X.shape), 1)


def grid(n=201, posting=POSTING):
    x = np.arange(n) * posting
    return np.meshgrid(x, x)  # X, Y (ny, nx)


def unit(x):
    return x / x.norm(dim=-1, keepdim=True)


def random_rays(n, k, seed, low=(200.0, 200.0, 400.0), high=(800.0, 800.0, 900.0), max_tilt_deg=50.0):
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(low, dtype=F64), torch.tensor(high, dtype=F64)
    origins = lo + (hi - lo) * torch.rand(n, 3, generator=g, dtype=F64)
    tilt = torch.deg2rad(max_tilt_deg * torch.rand(n, k, generator=g, dtype=F64))
    azimuth = 2 * math.pi * torch.rand(n, k, generator=g, dtype=F64)
    d = torch.stack([tilt.sin() * azimuth.cos(), tilt.sin() * azimuth.sin(), -tilt.cos()], dim=-1)
    return origins, d


@pytest.mark.parametrize("use_kernel", EXACT_PATHS)
def test_exact_ray_cast_of_a_tilted_plane_matches_the_analytic_range(use_kernel):
    X, Y = grid()
    a, b, c = 0.12, -0.07, 150.0  # z = a x + b y + c: bilinear interpolation is exact on a plane
    s = surface(a * X + b * Y + c, use_kernel=use_kernel)
    o, d = random_rays(64, 4, seed=1)
    ranges, hit = s.ray_cast(o, d)
    # o_z + t d_z = a (o_x + t d_x) + b (o_y + t d_y) + c
    t = (a * o[:, None, 0] + b * o[:, None, 1] + c - o[:, None, 2]) / (d[..., 2] - a * d[..., 0] - b * d[..., 1])
    p = o[:, None, :2] + t[..., None] * d[..., :2]
    on_map = ((p >= 0) & (p <= 1000.0)).all(dim=-1)
    assert 100 < int(on_map.sum()) < 256  # most beams land on the 1 km map, some leave it
    assert torch.equal(hit, on_map)
    np.testing.assert_allclose(ranges[hit].numpy(), t[hit].numpy(), rtol=0, atol=1e-4)  # float32 posts


@pytest.mark.parametrize("use_kernel", EXACT_PATHS)
def test_exact_ray_cast_finds_the_first_of_two_crossings(use_kernel):
    X, Y = grid()
    z = np.where(X < 500.0, 100.0, 300.0).astype(np.float64)  # a 200 m step (a wall) at x = 500 m
    s = surface(z, use_kernel=use_kernel)
    o = torch.tensor([[300.0, 500.0, 400.0]], dtype=F64)
    d = unit(torch.tensor([[[1.0, 0.0, -0.5]]], dtype=F64))  # reaches z = 300 before z = 100
    ranges, hit = s.ray_cast(o, d)
    # the wall's face is the bilinear ramp between x = 495 and 500 m; the ray reaches it at z ~ 300
    x_hit = 300.0 + float(ranges[0, 0]) * float(d[0, 0, 0])
    assert bool(hit[0, 0]) and 495.0 <= x_hit <= 500.0


@pytest.mark.parametrize("use_kernel", EXACT_PATHS)
def test_exact_misses_off_the_map_and_upwards(use_kernel):
    X, Y = grid()
    s = surface(0.0 * X + 100.0, use_kernel=use_kernel)
    o = torch.tensor([[500.0, 500.0, 400.0]], dtype=F64)
    d = unit(torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, -0.1], [0.0, 0.0, -1.0]]], dtype=F64))
    ranges, hit = s.ray_cast(o, d)
    assert hit[0].tolist() == [False, False, False, True]  # up, horizontal, leaves the 1 km map, down
    assert math.isinf(float(ranges[0, 0])) and float(ranges[0, 3]) == pytest.approx(300.0, abs=1e-9)


@pytest.mark.parametrize("use_kernel", EXACT_PATHS)
def test_exact_origin_under_the_surface_reads_zero(use_kernel):
    X, Y = grid()
    s = surface(0.0 * X + 100.0, use_kernel=use_kernel)
    ranges, hit = s.ray_cast(torch.tensor([[500.0, 500.0, 50.0]], dtype=F64),
                             torch.tensor([[[0.0, 0.0, -1.0]]], dtype=F64))
    assert bool(hit[0, 0]) and float(ranges[0, 0]) == 0.0


@pytest.mark.parametrize("height", [100.0, 190.0])
def test_fast_model_equals_the_exact_ray_cast_on_flat_ground(height):
    X, Y = grid()
    z = np.full(X.shape, height)
    z[0, 0], z[-1, -1] = 0.0, 380.0  # far corners: the plane stack still spans 0 to 380 m
    fast, exact = surface(z, "fast"), surface(z, "exact")
    assert fast.planes == 381
    o, d = random_rays(100, 4, seed=2, low=(300, 300, 400), high=(700, 700, 700), max_tilt_deg=25.0)  # on the map
    rf, hf = fast.ray_cast(o, d)
    rx, hx = exact.ray_cast(o, d)
    assert bool(hf.all() and hx.all())
    np.testing.assert_allclose(rf.numpy(), rx.numpy(), rtol=0, atol=1e-6)


def test_fast_model_by_hand_reads_the_ground_behind_a_ridge():
    """The paper's error: a beam that meets a ridge's face also meets the planes of the ground
    behind it; there a plane matches its post's elevation exactly, so the fast model reads the
    far ground instead of the ridge ("the far side of a terrain feature")."""
    X, Y = grid(n=401)
    z = np.full(X.shape, 0.0)
    z[(X >= 1000) & (X < 1100)] = 200.0  # a 100 m wide, 200 m high ridge
    z[-1, -1] = 380.0
    fast, exact = surface(z, "fast"), surface(z, "exact")
    o = torch.tensor([[600.0, 1000.0, 300.0]], dtype=F64)
    d = unit(torch.tensor([[[1.0, 0.0, -0.5]]], dtype=F64))  # 2 m forward per metre down
    rx, _ = exact.ray_cast(o, d)
    rf, _ = fast.ray_cast(o, d)
    per_metre_down = math.hypot(2.0, 1.0)
    # The face is the bilinear ramp z = 40 (x - 995) between the posts at 995 and 1000 m; the beam
    # z = 300 - (x - 600) / 2 meets it at x = 40400 / 40.5.
    assert float(rx[0, 0]) == pytest.approx((40400 / 40.5 - 600.0) / 2 * per_metre_down, abs=1e-6)
    assert float(rf[0, 0]) == pytest.approx(300.0 * per_metre_down, abs=1e-9)  # the ground at x = 1200 m


def test_fast_model_rules():
    X, Y = grid()
    z = np.full(X.shape, 100.0)
    z[0, 0], z[-1, -1] = 0.0, 200.0
    fast = surface(z, "fast")
    o = torch.tensor([[500.0, 500.0, 400.0], [990.0, 500.0, 400.0]], dtype=F64)
    d = unit(torch.tensor([[[1.0, 0.0, 0.0]], [[1.0, 0.0, -1.0]]], dtype=F64))
    ranges, hit = fast.ray_cast(o, d)
    assert not bool(hit[0, 0]) and math.isinf(float(ranges[0, 0]))  # parallel to the planes: a miss
    # The second beam's meeting points leave the 1 km map: the range to the middle plane (100 m).
    assert bool(hit[1, 0]) and float(ranges[1, 0]) == pytest.approx(300.0 * math.sqrt(2.0), abs=1e-9)
    o_low = torch.tensor([[500.0, 500.0, 150.0]], dtype=F64)  # below the top planes: negative t clipped to 0
    r_low, _ = fast.ray_cast(o_low, torch.tensor([[[0.0, 0.0, 1.0]]], dtype=F64))
    assert float(r_low[0, 0]) == 0.0


def test_frames_and_batching():
    """DTM position = r + target; one batched call equals ray-by-ray calls."""
    X, Y = grid()
    z = 100.0 + 30.0 * np.sin(X / 90.0) * np.cos(Y / 70.0)
    target = (500.0, 500.0, 200.0)
    for model in ("fast", "exact"):
        s = surface(z, model, target=target)
        o, d = random_rays(20, 4, seed=3, low=(-300, -300, 200), high=(300, 300, 700))
        ranges, hit = s.ray_cast(o, d)
        assert ranges.shape == hit.shape == (20, 4)
        for i in (0, 7, 19):
            ri, hi = s.ray_cast(o[i:i + 1], d[i:i + 1])
            np.testing.assert_allclose(ri[0].numpy(), ranges[i].numpy(), rtol=0, atol=1e-9)
        shifted = surface(z, model, target=(0.0, 0.0, 0.0))
        r0, _ = shifted.ray_cast(o + torch.tensor(target, dtype=F64), d)
        np.testing.assert_allclose(r0.numpy(), ranges.numpy(), rtol=0, atol=1e-9)


def test_altimeter_readings_over_a_height_field():
    X, Y = grid()
    s = surface(0.0 * X + 100.0, "exact", target=(500.0, 500.0, 100.0))
    spec = AltimeterSpec(beams=RADAR_FOUR, pointing=PointingLaw("fixed", (0.0, 0.0, -1.0)))
    r = torch.tensor([[0.0, 0.0, 400.0]], dtype=F64)
    v = torch.tensor([[0.0, 0.0, -10.0]], dtype=F64)
    obs = altimeter_readings(spec, s, r, v)
    slant = 400.0 / math.cos(math.pi / 8)  # beams pi/8 off the vertical, ground 400 m below
    np.testing.assert_allclose(obs[0, :4].numpy(), [slant] * 4, atol=1e-6)
    np.testing.assert_allclose(obs[0, 4:].numpy(), [-10.0 * math.cos(math.pi / 8)] * 4, atol=1e-9)


def test_spec_refuses_an_unknown_model():
    with pytest.raises(ValueError, match="fast"):
        replace(HeightField("a", "b"), model="slow")


@pytest.mark.skipif(not plane_stack.available(), reason="numba is not installed")
def test_compiled_plane_stack_picks_the_same_plane_as_the_torch_path():
    """The numba kernel and the (rays, planes) tensor path agree range for range on rough
    terrain (random hills, so ties and nearby planes occur), including the map's edges."""
    fast = surface(hills(), model="fast", target=(0.3, -0.7, 0.1))  # a target frame off the DTM's
    origins, d = random_rays(3000, 4, seed=5, low=(-100.0, -100.0, 150.0), high=(1100.0, 1100.0, 900.0))
    results = []
    for use_kernel in (True, False):
        fast.use_kernel = use_kernel
        results.append(fast.ray_cast(origins, d))
    (r_kernel, hit_kernel), (r_torch, hit_torch) = results
    assert torch.equal(hit_kernel, hit_torch)
    assert torch.equal(r_kernel, r_torch)
    assert hit_kernel.any() and (r_kernel[hit_kernel] > 0).any()
    # and ray by ray in the DTM frame, with the inside-the-map flag (altimeter accuracy reads it)
    o = (origins + torch.tensor(fast.spec.target_m))[:, None, :].expand_as(d).reshape(-1, 3).double()
    details = []
    for use_kernel in (True, False):
        fast.use_kernel = use_kernel
        details.append(fast.fast_detail(o, d.reshape(-1, 3).double()))
    for a, b in zip(*details):
        assert torch.equal(a, b)
    inside = details[0][2]
    assert inside.any() and not inside.all()  # both the map and the middle-plane fallback occur


@pytest.mark.skipif(not plane_stack.available(), reason="numba is not installed")
def test_plane_stack_kernel_skipping_blocks_keeps_the_lowest_of_tied_planes():
    """Elevations on a 0.5 m grid over 1 m planes: a post halfway between two planes ties them
    exactly, and the kernel, which scans only the blocks of planes its tile bounds leave, must
    still take the lower one, as the torch path's argmin over every plane does."""
    z = np.round(2.0 * hills(seed=8)) / 2.0
    fast = surface(z, model="fast")
    assert fast.planes % plane_stack.BLOCK != 0  # a last block cut short
    origins, d = random_rays(4000, 4, seed=9, low=(0.0, 0.0, 120.0), high=(1000.0, 1000.0, 600.0))
    results = []
    for use_kernel in (True, False):
        fast.use_kernel = use_kernel
        results.append(fast.ray_cast(origins, d))
    assert torch.equal(results[0][0], results[1][0]) and torch.equal(results[0][1], results[1][1])


@pytest.mark.skipif(not plane_stack.available(), reason="numba is not installed")
def test_exact_kernel_finds_the_marchs_crossings_or_earlier_ones_on_the_surface():
    """The cell-by-cell kernel and the torch march agree on rough terrain to 1e-6 m, except
    where the march steps over a grazed ridge: there the kernel's crossing is earlier, and
    every kernel crossing lies on the bilinear surface."""
    z = hills()
    kernel, march = surface(z), surface(z, use_kernel=False)
    origins, d = random_rays(3000, 4, seed=5, low=(-100.0, -100.0, 30.0), high=(1100.0, 1100.0, 900.0),
                             max_tilt_deg=80.0)
    (r_k, hit_k), (r_m, hit_m) = kernel.ray_cast(origins, d), march.ray_cast(origins, d)
    assert 2000 < int(hit_k.sum()) < 12000  # hits and misses (off the map) both occur
    assert torch.equal(hit_k | hit_m, hit_k)  # the kernel misses nothing the march hits
    both = hit_k & hit_m
    diff = (r_k - r_m)[both]
    assert (diff <= 1e-6).all()  # never later
    assert (diff.abs() <= 1e-6).float().mean() > 0.99  # grazes are rare (0.2 % of these low, tilted rays)
    p = origins[:, None, :] + r_k[..., None] * d
    # crossings past the entry (a ray entering the map through its side under the ground, or
    # starting under it, reads the entry: the march's first sample, range t_a or 0)
    t_a, _ = kernel.segment(origins[:, None, :].expand_as(d).reshape(-1, 3), d.reshape(-1, 3))
    rows = hit_k & (r_k > t_a.reshape(r_k.shape) + 1e-9)
    assert int(rows.sum()) > 0.9 * int(hit_k.sum())
    flat = kernel.elevations("cpu")
    surface_z = kernel.height(flat, p[..., 0][rows], p[..., 1][rows])
    np.testing.assert_allclose(p[..., 2][rows].numpy(), surface_z.numpy(), rtol=0, atol=1e-6)
