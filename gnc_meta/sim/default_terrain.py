"""The project's default exp3 terrain, generated from a seed (the paper's HiRISE DTM near
Uzboi Vallis is hundreds of MB and cannot be had here): a meandering valley between hills,
elevations 0 to 380 m, the ground under the target at (4000, 4000) m at 323.3 m (the authors'
map, REFERENCE) on the flank of a 350 m hill whose top is 200 m north, 8 km x 8 km after the
paper's reflect-and-join doubling (DEFAULT below). It is committed at data/dtm/exp3-default.npz;
`gnc-meta dtm default` writes it again. Here, below the experiments, so that an experiment's
variant can generate a map (`generated_map`); importing real maps is gnc_meta.world.dtm.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnc_meta.common import io
from gnc_meta.common.layout import number_text
from gnc_meta.sim.terrain import TerrainError, TerrainMap, file_sha256, resolve, terrain_bytes


@dataclass(frozen=True)
class DefaultTerrain:
    """How the default exp3 map is made (every number of it is here)."""

    seed: int = 20190603
    posting_m: float = 5.0  # [m] the paper's map had 1 m posts; 5 m keeps the file at ~2 MB
    half_width_m: float = 4000.0  # x span of the random draws (hills, and where they sit)
    # The half map's x extent, where the doubling reflects it (paper: "we doubled the map size by
    # reflecting the map"; where the authors' seam lies it does not say). 4000: through the
    # target's north-south line. Beyond half_width_m the map goes on with hills of its own (a
    # second random stream), so that west of x = half_width_m it keeps its draws (its heights are
    # rescaled to elevation_range_m with the rest, so they move by a few metres).
    seam_x_m: float = 4000.0
    height_m: float = 8000.0  # y extent
    target_xy_m: tuple[float, float] = (4000.0, 4000.0)  # paper: target at (4000, 4000, 400) in the DTM frame
    # REFERENCE, Exp3: the authors' map is 323.28 m under the target (323.3 to our decimetre).
    target_ground_m: float = 323.3
    hill_top_m: float = 350.0  # paper: "50m above the top of a hill at 350m elevation"
    # Where that hill top is: our choice (REFERENCE puts it near, not under, the target); on the
    # default seam, so that the mirror image does not make it two tops.
    hill_top_xy_m: tuple[float, float] = (4000.0, 4200.0)
    elevation_range_m: tuple[float, float] = (0.0, 380.0)  # paper: "DTM elevations range from 0 to 380m"
    quantum_m: float = 0.1  # stored in decimetres (uint16)
    hills: int = 60  # random Gaussian hills
    waves: int = 400  # random sinusoids: the texture (as tall as the hills; see drawn_relief)
    south_smooth_m: float = 2500.0  # below this y the texture and hills fade (the smoother southern site)
    # Beyond the recipe: a north-south tilt [m per km of y, zero on the target's row] added to the
    # relief before the rescale to elevation_range_m, to test what a large-scale ramp does.
    tilt_y_m_per_km: float = 0.0
    # The same east-west [m per km of x east of the seam, where the descents fly; zero on the
    # seam]: added to the half map as the opposite slope, which its mirror image turns round.
    tilt_x_m_per_km: float = 0.0
    # Beyond the recipe: a real relief (a name in RELIEFS) in place of the drawn valley, hills
    # and texture, then rescaled, given the target's hill and doubled as the drawn one is.
    relief: str = ""
    # Beyond the recipe: the texture (the sinusoids) of another seed's map over this seed's valley
    # and hills (0: this seed's own), to tell which of the two makes a map easy to read.
    texture_seed: int = 0


DEFAULT = DefaultTerrain()
DEFAULT_PATH = "data/dtm/exp3-default.npz"


def reflect_join(elevation: np.ndarray, axis: str = "x") -> np.ndarray:
    """The map joined with its mirror image along +x (or +y), sharing the seam posts:
    (ny, nx) -> (ny, 2 nx - 1) for "x"."""
    if axis == "x":
        return np.concatenate([elevation, elevation[:, -2::-1]], axis=1)
    if axis == "y":
        return np.concatenate([elevation, elevation[-2::-1, :]], axis=0)
    raise TerrainError(f"--double must be x, y or none, got {axis!r}")


# Real reliefs a map may take (DefaultTerrain.relief): (file, its sha256, its posts' x and y
# spacing [m], the file's elevation array's key). data/dtm/README.md says where each is from.
RELIEFS = {
    # matplotlib's sample DEM of the Jacksboro fault, Tennessee: 3 arc-second posts, 74.5 m
    # east-west x 92.5 m north-south at its 36.6 deg latitude, row 0 northmost (Earth, not Mars:
    # no Mars DTM of that size can be had here).
    "jacksboro": ("data/dtm/relief/jacksboro.npz", "d493f50a33e82a4420494c54d1fca1539d177bdc27ab190bc5fe6e92f62fb637",
                  (74.5, 92.5), "elevation"),
}


def real_relief(params: DefaultTerrain, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The real relief params.relief (RELIEFS) [m] on the half map's posts x (nx,), y (ny,),
    bilinear between its own posts, north up. Where on the relief: the half map's centre on
    the relief's centre moved by the shortest step (a 500 m grid) that puts the rescaled ground
    under the target within 20 m below params.target_ground_m, so that the target's hill
    (target_hill) raises it little; a rule of geometry, chosen before any training on it."""
    if params.relief not in RELIEFS:
        raise ValueError(f"no relief named {params.relief!r}; one of {', '.join(RELIEFS)}")
    path, sha256, (dx, dy), key = RELIEFS[params.relief]
    full = resolve(path)
    if not full.is_file() or file_sha256(full) != sha256:
        raise TerrainError(f"{path} is missing or not the committed file (sha256 {sha256[:12]}...)")
    with np.load(full, allow_pickle=False) as data:
        z = data[key].astype(np.float64)[::-1]  # row 0 southmost, as the map's y
    rows, cols = z.shape
    spare_x, spare_y = (cols - 1) * dx - (x[-1] - x[0]), (rows - 1) * dy - (y[-1] - y[0])
    if spare_x < 0 or spare_y < 0:
        raise TerrainError(f"relief {params.relief} ({(cols - 1) * dx:g} x {(rows - 1) * dy:g} m) is smaller than the half map")

    def sampled(ox: float, oy: float) -> np.ndarray:
        u = (x - (x[0] + x[-1]) / 2 + ox) / dx + (cols - 1) / 2  # fractional column of each post
        v = (y - (y[0] + y[-1]) / 2 + oy) / dy + (rows - 1) / 2
        j, i = np.minimum(u.astype(int), cols - 2), np.minimum(v.astype(int), rows - 2)
        fu, fv = (u - j)[None, :], (v - i)[:, None]
        return ((1 - fv) * ((1 - fu) * z[i][:, j] + fu * z[i][:, j + 1])
                + fv * ((1 - fu) * z[i + 1][:, j] + fu * z[i + 1][:, j + 1]))

    lo, hi = params.elevation_range_m
    tj, ti = round(params.target_xy_m[0] / params.posting_m), round(params.target_xy_m[1] / params.posting_m)
    steps = [(ox, oy) for ox in np.arange(-spare_x // 2 // 500, spare_x // 2 // 500 + 1) * 500.0
             for oy in np.arange(-spare_y // 2 // 500, spare_y // 2 // 500 + 1) * 500.0]
    for ox, oy in sorted(steps, key=lambda o: (np.hypot(*o), o)):
        relief = sampled(ox, oy)
        ground = lo + (hi - lo) * (relief[ti, tj] - relief.min()) / (relief.max() - relief.min())
        if params.target_ground_m - 20.0 <= ground < params.target_ground_m:
            return relief
    raise ValueError(f"no place on relief {params.relief} puts {params.target_ground_m:g} m under the target")


def drawn_relief(params: DefaultTerrain, x: np.ndarray, y: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """The recipe's relief [m] on the half map's posts x (nx,), y (ny,) (X, Y their grids),
    before its rescale: the valley, the hills and the texture, drawn from params.seed."""
    rng = np.random.default_rng(params.seed)
    # A valley meandering north-south, 1.5 km from the seam, 200 m deep.
    centre = 2200.0 + 500.0 * np.sin(2 * np.pi * Y / 6000.0 + 0.7)
    z = 200.0 * (1.0 - np.exp(-((X - centre) / 700.0) ** 2))
    # Fades the texture and hills towards the south (low y): less terrain diversity there.
    north = np.clip(Y / params.south_smooth_m, 0.25, 1.0)
    # Hills and texture are sums of separable terms, f(x) g(y), summed as matrix products.
    cx, cy = rng.uniform(0, params.half_width_m, params.hills), rng.uniform(0, params.height_m, params.hills)
    amp, width = rng.uniform(20.0, 130.0, params.hills), rng.uniform(120.0, 600.0, params.hills)
    extra = round(params.hills * (params.seam_x_m - params.half_width_m) / params.half_width_m)
    if extra:  # the same density of hills east of the draws' span, from their own stream
        more = np.random.default_rng([params.seed, 1])
        cx = np.r_[cx, more.uniform(params.half_width_m, params.seam_x_m, extra)]
        cy = np.r_[cy, more.uniform(0, params.height_m, extra)]
        amp, width = np.r_[amp, more.uniform(20.0, 130.0, extra)], np.r_[width, more.uniform(120.0, 600.0, extra)]
    gx = np.exp(-(x[None, :] - cx[:, None]) ** 2 / (2 * width[:, None] ** 2))  # (hills, nx)
    gy = amp[:, None] * np.exp(-(y[None, :] - cy[:, None]) ** 2 / (2 * width[:, None] ** 2))  # (hills, ny)
    relief = gy.T @ gx
    # Texture: sinusoids with random directions, wavelengths 30 m to 1 km, amplitude 1.2 % of
    # the wavelength. Not a fine roughness: the long waves make it about 55 m in standard deviation
    # before the rescale, near the hills' 70 m and the valley's 70 m (docs/findings.md, map study).
    # sin(a + b) = sin a cos b + cos a sin b splits x from y.
    if params.texture_seed:  # that seed's stream where its own map draws its texture: past its hills
        rng = np.random.default_rng(params.texture_seed)
        rng.uniform(size=4 * params.hills)
    wavelength = np.exp(rng.uniform(np.log(30.0), np.log(1000.0), params.waves))
    angle, phase = rng.uniform(0, np.pi, params.waves), rng.uniform(0, 2 * np.pi, params.waves)
    k = 2 * np.pi / wavelength
    ax = k[:, None] * np.cos(angle)[:, None] * x[None, :] + phase[:, None]  # (waves, nx)
    by = k[:, None] * np.sin(angle)[:, None] * y[None, :]  # (waves, ny)
    a = 0.012 * wavelength[:, None]
    relief += (a * np.cos(by)).T @ np.sin(ax) + (a * np.sin(by)).T @ np.cos(ax)
    z += north * relief
    return z


def generate_default(params: DefaultTerrain = DEFAULT) -> tuple[TerrainMap, np.ndarray]:
    """The default map and its stored decimetre values (uint16), from `params` alone."""
    post = params.posting_m
    if params.seam_x_m < params.half_width_m:
        raise ValueError(f"the seam ({params.seam_x_m:g} m) must not be west of the draws' span ({params.half_width_m:g} m)")
    x = np.arange(round(params.seam_x_m / post) + 1) * post  # (nx,)
    y = np.arange(round(params.height_m / post) + 1) * post  # (ny,)
    X, Y = np.meshgrid(x, y)  # (ny, nx)
    z = real_relief(params, x, y) if params.relief else drawn_relief(params, x, y, X, Y)
    z += params.tilt_y_m_per_km * (Y - params.target_xy_m[1]) / 1000.0
    z -= params.tilt_x_m_per_km * (X - params.seam_x_m) / 1000.0
    lo, hi = params.elevation_range_m
    z = lo + (hi - lo) * (z - z.min()) / (z.max() - z.min())
    z = target_hill(z, X, Y, params)
    z = np.clip(z, lo, hi)
    tx, ty = params.target_xy_m
    raw = np.round(reflect_join(z) / params.quantum_m).astype(np.uint16)
    relief = f"the real relief {params.relief}" if params.relief else "valley and hills"
    source = (f"gnc-meta default exp3 terrain (gnc_meta.world.dtm.DefaultTerrain, seed {params.seed}): {relief}, "
              f"{lo:g} to {hi:g} m, {params.target_ground_m:g} m under the target at ({tx:g}, {ty:g}) m "
              f"on a hill with its {params.hill_top_m:g} m top at {params.hill_top_xy_m}, {post:g} m posts, "
              "reflected and joined along x"
              + (f" about x = {params.seam_x_m:g} m" if params.seam_x_m != params.half_width_m else ""))
    terrain = TerrainMap((raw * params.quantum_m).astype(np.float32), post, (0.0, 0.0), source)
    return terrain, raw


GENERATED_DIR = "data/dtm/generated"  # git-ignored: maps the code writes again when they are needed


# What each generated map's file was made from: {path: the DefaultTerrain fields changed}.
GENERATED_PARAMS: dict[str, dict] = {}
# The fields a generated map may change: (their name in the file's name, their type).
_FIELDS = {"seam_x_m": ("seam", float), "seed": ("seed", int), "tilt_y_m_per_km": ("tilt-y", float),
           "tilt_x_m_per_km": ("tilt-x", float), "relief": ("relief", str),
           "texture_seed": ("texture", int)}


@functools.lru_cache(maxsize=None)
def _generated(changes: tuple[tuple[str, float], ...]) -> tuple[str, str]:
    params = dataclasses.replace(DEFAULT, **dict(changes))
    terrain, raw = generate_default(params)
    data = terrain_bytes(terrain, raw, scale_m=params.quantum_m)
    name = "-".join(f"{_FIELDS[key][0]}-{value if isinstance(value, str) else number_text(value)}"
                    for key, value in changes) or "default"
    sha, path = io.sha256(data), f"{GENERATED_DIR}/exp3-{name}.npz"
    full = resolve(path)
    if not full.is_file() or file_sha256(full) != sha:
        full.parent.mkdir(parents=True, exist_ok=True)
        io.atomic_write(full, lambda p: p.write_bytes(data))
    GENERATED_PARAMS[path] = dict(changes)
    return path, sha


def generated_map(**changes) -> tuple[str, str]:
    """The default map with some of its DefaultTerrain fields changed (seam_x_m, seed,
    tilt_y_m_per_km, tilt_x_m_per_km, relief, texture_seed): (path, sha256) of its file under GENERATED_DIR, generated here (once a
    process) and written when the file is absent or differs, so that the file always matches this
    code. A ValueError when no hill gives the target's ground height on that relief."""
    typed = {key: _FIELDS[key][1](value) for key, value in changes.items()}
    return _generated(tuple((key, typed[key]) for key in _FIELDS if key in typed and typed[key] != getattr(DEFAULT, key)))


def target_hill(z: np.ndarray, X: np.ndarray, Y: np.ndarray, params: DefaultTerrain) -> np.ndarray:
    """The half map z (ny, nx) at posts X, Y [m] blended towards the hill-top level with a
    Gaussian weight w about the hill top: z + w (hill_top - z). At the top w = 1, so the top is
    exactly hill_top_m and, where the map was below it, nothing rises above it (the top stays the
    top, the hill keeps some texture on its flanks); the weight's width is the one that gives
    target_ground_m under the target."""
    post, (hx, hy), (tx, ty) = params.posting_m, params.hill_top_xy_m, params.target_xy_m
    ground = z[round(ty / post), round(tx / post)]
    w_target = (params.target_ground_m - ground) / (params.hill_top_m - ground)
    if not 0.0 < w_target < 1.0 or (hx, hy) == (tx, ty):
        raise ValueError(f"no hill from {params.hill_top_m:g} m at {params.hill_top_xy_m} gives "
                           f"{params.target_ground_m:g} m under the target over the map's {ground:.1f} m")
    two_sigma2 = ((tx - hx) ** 2 + (ty - hy) ** 2) / np.log(1.0 / w_target)
    w = np.exp(-((X - hx) ** 2 + (Y - hy) ** 2) / two_sigma2)
    return z + w * (params.hill_top_m - z)


def write_default(path: Path, params: DefaultTerrain = DEFAULT) -> str:
    """Write the default map to `path`; its sha256."""
    terrain, raw = generate_default(params)
    data = terrain_bytes(terrain, raw, scale_m=params.quantum_m)
    io.atomic_write(path, lambda p: p.write_bytes(data))
    return io.sha256(data)
