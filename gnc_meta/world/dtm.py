"""Terrain for experiment 3: importing real DTMs and the project's default map.

`import_dtm` reads a PDS3 .IMG DTM with its label (HiRISE's format: `pvl` reads the
label, numpy the raster), a GeoTIFF (through rasterio, when installed) or a .npy /
.npz array; turns no-data values into holes and fills them from their neighbours;
crops and resamples to a posting; applies the paper's reflect-and-join doubling
("we doubled the map size by reflecting the map and joining it with original map");
and writes the project's terrain file (gnc_meta.sim.terrain) with its sha256.

`default_terrain` is the map the exp3 experiments use, generated from a seed (the paper's
HiRISE DTM near Uzboi Vallis is hundreds of MB and cannot be had here): a meandering
valley between hills, elevations 0 to 380 m, the ground under the target at (4000, 4000) m
at 323.3 m (the authors' map, REFERENCE) on the flank of a 350 m hill whose top is 200 m north,
8 km x 8 km after doubling (DEFAULT below). It is committed at
data/dtm/exp3-default.npz; `gnc-meta dtm default` writes it again, the same bytes.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnc_meta.common import io
from gnc_meta.sim.terrain import TerrainError, TerrainMap, file_sha256, terrain_bytes

PDS_MISSING_BITS = 0xFF7FFFFB  # HiRISE DTM MISSING_CONSTANT (float32 bits, about -3.4e38)


@dataclass(frozen=True)
class DefaultTerrain:
    """How the default exp3 map is made (every number of it is here)."""

    seed: int = 20190603
    posting_m: float = 5.0  # [m] the paper's map had 1 m posts; 5 m keeps the file at ~2 MB
    half_width_m: float = 4000.0  # x span of the random draws (hills, and where they sit)
    # The half map's x extent, where the doubling reflects it (paper: "we doubled the map size by
    # reflecting the map"; where the authors' seam lies it does not say). 4000: through the
    # target's north-south line. Beyond half_width_m the map goes on with hills of its own (a
    # second random stream), so that the map west of x = half_width_m does not change.
    seam_x_m: float = 4000.0
    height_m: float = 8000.0  # y extent
    target_xy_m: tuple[float, float] = (4000.0, 4000.0)  # paper: target at (4000, 4000, 400) in the DTM frame
    # REFERENCE, Exp3: the authors' map is 323.28 m under the target (323.3 to our decimetre).
    target_ground_m: float = 323.3
    hill_top_m: float = 350.0  # paper: "50m above the top of a hill at 350m elevation"
    # Where that hill top is: our choice (REFERENCE puts it near, not under, the target); on the
    # seam of the doubling, so that the mirror image does not make it two tops.
    hill_top_xy_m: tuple[float, float] = (4000.0, 4200.0)
    elevation_range_m: tuple[float, float] = (0.0, 380.0)  # paper: "DTM elevations range from 0 to 380m"
    quantum_m: float = 0.1  # stored in decimetres (uint16)
    hills: int = 60  # random Gaussian hills
    waves: int = 400  # random sinusoids: the rough texture
    south_smooth_m: float = 2500.0  # below this y the texture and hills fade (the smoother southern site)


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


def generate_default(params: DefaultTerrain = DEFAULT) -> tuple[TerrainMap, np.ndarray]:
    """The default map and its stored decimetre values (uint16), from `params` alone."""
    rng = np.random.default_rng(params.seed)
    post = params.posting_m
    if params.seam_x_m < params.half_width_m:
        raise ValueError(f"the seam ({params.seam_x_m:g} m) must not be west of the draws' span ({params.half_width_m:g} m)")
    x = np.arange(round(params.seam_x_m / post) + 1) * post  # (nx,)
    y = np.arange(round(params.height_m / post) + 1) * post  # (ny,)
    X, Y = np.meshgrid(x, y)  # (ny, nx)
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
    # Rough texture: sinusoids with random directions, wavelengths 30 m to 1 km, amplitude
    # 1.2 % of the wavelength; sin(a + b) = sin a cos b + cos a sin b splits x from y.
    wavelength = np.exp(rng.uniform(np.log(30.0), np.log(1000.0), params.waves))
    angle, phase = rng.uniform(0, np.pi, params.waves), rng.uniform(0, 2 * np.pi, params.waves)
    k = 2 * np.pi / wavelength
    ax = k[:, None] * np.cos(angle)[:, None] * x[None, :] + phase[:, None]  # (waves, nx)
    by = k[:, None] * np.sin(angle)[:, None] * y[None, :]  # (waves, ny)
    a = 0.012 * wavelength[:, None]
    relief += (a * np.cos(by)).T @ np.sin(ax) + (a * np.sin(by)).T @ np.cos(ax)
    z += north * relief
    lo, hi = params.elevation_range_m
    z = lo + (hi - lo) * (z - z.min()) / (z.max() - z.min())
    z = target_hill(z, X, Y, params)
    z = np.clip(z, lo, hi)
    tx, ty = params.target_xy_m
    raw = np.round(reflect_join(z) / params.quantum_m).astype(np.uint16)
    source = (f"gnc-meta default exp3 terrain (gnc_meta.world.dtm.DefaultTerrain, seed {params.seed}): valley and "
              f"hills, {lo:g} to {hi:g} m, {params.target_ground_m:g} m under the target at ({tx:g}, {ty:g}) m "
              f"on a hill with its {params.hill_top_m:g} m top at {params.hill_top_xy_m}, {post:g} m posts, "
              "reflected and joined along x"
              + (f" about x = {params.seam_x_m:g} m" if params.seam_x_m != params.half_width_m else ""))
    terrain = TerrainMap((raw * params.quantum_m).astype(np.float32), post, (0.0, 0.0), source)
    return terrain, raw


GENERATED_DIR = "data/dtm/generated"  # git-ignored: maps the code writes again when they are needed


@functools.lru_cache(maxsize=None)
def seam_map(seam_x_m: float) -> tuple[str, str]:
    """The default map with its doubling seam at DTM x = `seam_x_m` (DefaultTerrain.seam_x_m):
    (path, sha256) of its file under GENERATED_DIR, generated here (once a process) and written
    when the file is absent or differs, so that the file always matches this code."""
    from gnc_meta.sim.terrain import resolve

    params = dataclasses.replace(DEFAULT, seam_x_m=float(seam_x_m))
    terrain, raw = generate_default(params)
    data = terrain_bytes(terrain, raw, scale_m=params.quantum_m)
    sha, path = io.sha256(data), f"{GENERATED_DIR}/exp3-seam-{seam_x_m:g}.npz"
    full = resolve(path)
    if not full.is_file() or file_sha256(full) != sha:
        full.parent.mkdir(parents=True, exist_ok=True)
        io.atomic_write(full, lambda p: p.write_bytes(data))
    return path, sha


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
    from gnc_meta.common import io

    terrain, raw = generate_default(params)
    data = terrain_bytes(terrain, raw, scale_m=params.quantum_m)
    io.atomic_write(path, lambda p: p.write_bytes(data))
    return io.sha256(data)


# ----- import ------------------------------------------------------------------

@dataclass
class Raster:
    """A source DTM: elevations with NaN holes, and its post spacing if the file says."""

    elevation: np.ndarray  # (rows, cols) float64 [m], NaN = no data; row 0 is north (image order)
    posting_m: tuple[float, float] | None  # (x, y) spacing [m]
    description: str


MAX_ABS_HEIGHT_M = 1e5  # [m] no planetary surface lies 100 km from its datum (Olympus Mons: 22 km)


def _label_number(path: Path, block, key: str, default=None, integer: bool = False,
                  low: float = -math.inf, high: float = math.inf) -> int | float:
    """The number `key` of a PDS3 label block, checked: a number (an integer where `integer`),
    finite and in [low, high]; `default` when the label lacks it."""
    if key not in block:
        if default is None:
            raise TerrainError(f"PDS3 label of {path} has no {key}")
        return default
    raw = block[key]
    value = getattr(raw, "value", raw)
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if ok:
        ok = math.isfinite(value) and (not integer or float(value).is_integer()) and low <= value <= high
    if not ok:
        kind = "an integer" if integer else "a number"
        shown = [f"{int(b):,}" if integer and math.isfinite(b) else f"{b:g}" for b in (low, high)]
        span = f" in [{shown[0]}, {shown[1]}]" if math.isfinite(low) or math.isfinite(high) else ""
        raise TerrainError(f"PDS3 label of {path}: {key} = {str(raw)[:40]!r} is not {kind}{span}")
    return int(value) if integer else value  # an int stays an int (a MISSING_CONSTANT's float bits)


def read_pds(path: Path) -> Raster:
    """A PDS3 image (.IMG with an attached label, or a detached .LBL beside it)."""
    with warnings.catch_warnings():  # pvl 1.3 warns that its own Units class (<METERS/PIXEL>) is deprecated
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        return _read_pds(path)


def _read_pds(path: Path) -> Raster:
    try:
        import pvl
    except ImportError:
        raise TerrainError("reading PDS3 .IMG files needs pvl: pip install pvl") from None
    label_path = next((p for p in (path.with_suffix(".LBL"), path.with_suffix(".lbl")) if p.is_file()), path)
    try:
        label = pvl.load(str(label_path))
    except Exception as exc:
        raise TerrainError(f"cannot read the PDS3 label of {path} ({type(exc).__name__}); is it a PDS3 image?") from None
    if "IMAGE" not in label:
        raise TerrainError(f"PDS3 label of {path} has no IMAGE object")
    image = label["IMAGE"]
    lines = _label_number(path, image, "LINES", integer=True, low=1, high=2 ** 31)
    samples = _label_number(path, image, "LINE_SAMPLES", integer=True, low=1, high=2 ** 31)
    bits = _label_number(path, image, "SAMPLE_BITS", integer=True, low=1, high=64)
    sample_type = str(image["SAMPLE_TYPE"]).upper()
    kinds = {("PC_REAL", 32): "<f4", ("IEEE_REAL", 32): ">f4", ("REAL", 32): ">f4", ("PC_REAL", 64): "<f8",
             ("IEEE_REAL", 64): ">f8", ("LSB_INTEGER", 16): "<i2", ("MSB_INTEGER", 16): ">i2",
             ("LSB_INTEGER", 32): "<i4", ("MSB_INTEGER", 32): ">i4"}
    if (sample_type, bits) not in kinds:
        raise TerrainError(f"{path}: unsupported SAMPLE_TYPE {sample_type} with {bits} bits")
    pointer = label.get("^IMAGE")
    record_bytes = _label_number(path, label, "RECORD_BYTES", default=1, integer=True, low=1, high=2 ** 31)
    if isinstance(pointer, (list, tuple)):  # ("FILE.IMG", record)
        if len(pointer) != 2:
            raise TerrainError(f"PDS3 label of {path}: ^IMAGE = {str(pointer)[:40]!r} is not (\"FILE\", record)")
        data_path = path.parent / str(pointer[0])
        record = _label_number(path, {"^IMAGE": pointer[1]}, "^IMAGE", integer=True, low=1, high=2 ** 53)
    else:
        data_path = path
        record = _label_number(path, label, "^IMAGE", default=1, integer=True, low=1, high=2 ** 53)
    offset = record - 1 if getattr(pointer, "units", "") == "BYTES" else (record - 1) * record_bytes
    dtype = np.dtype(kinds[(sample_type, bits)])
    try:
        size = data_path.stat().st_size
    except OSError as exc:
        raise TerrainError(f"cannot read {data_path}, the image of {path}: {exc.strerror}") from None
    if offset + lines * samples * dtype.itemsize > size:
        raise TerrainError(f"{data_path} is truncated: its label says {lines} x {samples} samples from byte "
                           f"{offset}, {offset + lines * samples * dtype.itemsize:,} bytes, the file has {size:,}")
    raw = np.fromfile(data_path, dtype=dtype, count=lines * samples, offset=offset)
    if raw.size != lines * samples:
        raise TerrainError(f"{data_path} is truncated: {raw.size} of {lines} x {samples} samples")
    z = raw.reshape(lines, samples).astype(np.float64)
    scale = _label_number(path, image, "SCALING_FACTOR", default=1.0, low=-1e30, high=1e30)
    base = _label_number(path, image, "OFFSET", default=0.0, low=-1e30, high=1e30)
    if scale == 0:
        raise TerrainError(f"PDS3 label of {path}: SCALING_FACTOR is 0")
    holes = ~np.isfinite(z)
    for key in ("MISSING_CONSTANT", "CORE_NULL", "NULL"):
        if key in image:
            missing = _label_number(path, image, key)
            if isinstance(missing, int) and dtype.kind == "f" and missing > 2 ** 31:  # 16#FF7FFFFB#: float bits
                missing = np.array([missing], np.uint32).view(np.float32)[0]
            holes |= raw.reshape(lines, samples) == np.asarray(missing).astype(dtype)
    if "VALID_MINIMUM" in image:
        holes |= z < _label_number(path, image, "VALID_MINIMUM")
    z = np.where(holes, np.nan, base + scale * z)
    posting = None
    projection = label.get("IMAGE_MAP_PROJECTION")
    if projection is not None and "MAP_SCALE" in projection:
        spacing = _label_number(path, projection, "MAP_SCALE", low=1e-9, high=1e9)
        if str(getattr(projection["MAP_SCALE"], "units", "METERS/PIXEL")).upper().startswith("KM"):
            spacing *= 1000.0
        posting = (spacing, spacing)
    return Raster(z, posting, f"PDS3 {path.name} ({lines} x {samples})")


def read_geotiff(path: Path) -> Raster:
    try:
        import rasterio
    except ImportError:
        raise TerrainError("reading GeoTIFF needs rasterio (pip install rasterio), or convert the map to .npy "
                           "and pass --source-posting") from None
    try:
        with rasterio.open(path) as src:
            z = src.read(1).astype(np.float64)
            if src.nodata is not None:
                z[z == src.nodata] = np.nan
            a, e = src.transform.a, src.transform.e
            posting = (abs(a), abs(e)) if src.crs is None or src.crs.is_projected else None
    except rasterio.errors.RasterioError as exc:
        raise TerrainError(f"cannot read GeoTIFF {path}: {exc}") from None
    return Raster(z, posting, f"GeoTIFF {path.name}")


def read_array(path: Path) -> Raster:
    """.npy (one 2-D array) or .npz (key 'elevation', or its only array)."""
    try:
        data = np.load(path, allow_pickle=False)
        if isinstance(data, np.ndarray):
            z = data
        else:
            with data:
                keys = data.files
                key = "elevation" if "elevation" in keys else (keys[0] if len(keys) == 1 else None)
                if key is None:
                    held = f"the arrays {', '.join(keys)}" if keys else "no arrays"
                    raise TerrainError(f"{path} holds {held}; it needs an 'elevation' array")
                z = data[key]
    except TerrainError:
        raise
    except Exception as exc:
        raise TerrainError(f"cannot read {path} ({type(exc).__name__}); it is truncated or not a numpy file") from None
    if z.ndim != 2 or z.dtype.kind not in "iuf":
        raise TerrainError(f"{path} holds a {z.dtype} array of shape {z.shape}, not a 2-D elevation map")
    return Raster(z.astype(np.float64), None, f"{path.name} ({z.shape[0]} x {z.shape[1]})")


def read_raster(path: Path) -> Raster:
    if not path.is_file():
        raise TerrainError(f"no such file {path}")
    suffix = path.suffix.lower()
    if suffix == ".img":
        return read_pds(path)
    if suffix in (".tif", ".tiff"):
        return read_geotiff(path)
    if suffix in (".npy", ".npz"):
        return read_array(path)
    raise TerrainError(f"{path}: unknown DTM format {suffix!r}; use a PDS3 .IMG, a GeoTIFF, .npy or .npz")


def check_heights(path: Path, z: np.ndarray) -> None:
    """Refuse a map whose heights (NaN = no data) include an infinity or an absurd value."""
    known = z[~np.isnan(z)]
    bad = known[~(np.abs(known) <= MAX_ABS_HEIGHT_M)]
    if bad.size:
        raise TerrainError(f"{path} has {bad.size:,} height(s) like {bad[0]:g} m, not finite or beyond "
                           f"+-{MAX_ABS_HEIGHT_M:g} m; mark no-data posts NaN (or pass --nodata VALUE)")


def fill_holes(z: np.ndarray) -> np.ndarray:
    """No-data (NaN) cells filled, ring by ring, with the mean of their filled neighbours."""
    z = z.copy()
    holes = np.isnan(z)
    while holes.any():
        padded = np.pad(np.where(holes, 0.0, z), 1)
        known = np.pad(~holes, 1).astype(np.float64)
        total = sum(padded[1 + di:padded.shape[0] - 1 + di, 1 + dj:padded.shape[1] - 1 + dj]
                    for di in (-1, 0, 1) for dj in (-1, 0, 1))
        count = sum(known[1 + di:known.shape[0] - 1 + di, 1 + dj:known.shape[1] - 1 + dj]
                    for di in (-1, 0, 1) for dj in (-1, 0, 1))
        ring = holes & (count > 0)
        z[ring] = total[ring] / count[ring]
        holes &= ~ring
    return z


RESAMPLE_BYTES_PER_POST = 8 * 8  # float64, with the bilinear blend's temporaries


def resample(z: np.ndarray, spacing: tuple[float, float], posting: float) -> np.ndarray:
    """Bilinear resampling of a (rows, cols) map with post spacing (x, y) to square posts."""
    rows, cols = z.shape
    nx = int(np.floor((cols - 1) * spacing[0] / posting + 1e-9)) + 1
    ny = int(np.floor((rows - 1) * spacing[1] / posting + 1e-9)) + 1
    if nx < 2 or ny < 2:
        raise TerrainError(f"a {rows} x {cols} map at {spacing[0]:g} x {spacing[1]:g} m posts is smaller than "
                           f"two {posting:g} m posts; pick a finer --posting")
    io.check_memory(nx * ny, RESAMPLE_BYTES_PER_POST, f"posts ({ny:,} x {nx:,} at {posting:g} m)",
                    "pick a coarser --posting", TerrainError)
    fx = np.minimum(np.arange(nx) * posting / spacing[0], cols - 1)
    fy = np.minimum(np.arange(ny) * posting / spacing[1], rows - 1)
    j, i = np.minimum(fx.astype(int), cols - 2), np.minimum(fy.astype(int), rows - 2)
    a, b = (fx - j)[None, :], (fy - i)[:, None]
    return ((1 - b) * ((1 - a) * z[np.ix_(i, j)] + a * z[np.ix_(i, j + 1)])
            + b * ((1 - a) * z[np.ix_(i + 1, j)] + a * z[np.ix_(i + 1, j + 1)]))


@dataclass(frozen=True)
class ImportOptions:
    posting_m: float | None = None  # output posts [m]; None: the source's spacing (must be square)
    source_posting_m: tuple[float, float] | None = None  # the source's (x, y) spacing when the file lacks it
    nodata: float | None = None  # an extra no-data value
    crop: tuple[int, int, int, int] | None = None  # (row0, col0, rows, cols) in source pixels
    double: str = "x"  # reflect-and-join along "x", "y" or "none"
    rezero: bool = True  # shift so the lowest elevation is 0 m (the paper's map: 0 to 380 m)


def import_dtm(path: Path, out: Path, options: ImportOptions = ImportOptions()) -> tuple[TerrainMap, str]:
    """Read `path`, process it as `options` say, write the terrain file `out`; (map, sha256)."""
    from gnc_meta.common import io

    raster = read_raster(path)
    z = raster.elevation
    if options.nodata is not None:
        z = np.where(z == options.nodata, np.nan, z)
    if options.crop is not None:
        r0, c0, nr, nc = options.crop
        if min(nr, nc) < 2 or r0 < 0 or c0 < 0 or r0 + nr > z.shape[0] or c0 + nc > z.shape[1]:
            raise TerrainError(f"--crop {r0},{c0},{nr},{nc} is not inside the {z.shape[0]} x {z.shape[1]} map "
                               "(row0,col0,rows,cols with at least 2 rows and columns)")
        z = z[r0:r0 + nr, c0:c0 + nc]
    check_heights(path, z)
    valid = np.isfinite(z)
    if not valid.any():
        raise TerrainError(f"{path} has no valid elevation (every cell is no-data)")
    rows, cols = np.nonzero(valid.any(axis=1))[0], np.nonzero(valid.any(axis=0))[0]
    z = z[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]  # the valid bounding box
    if min(z.shape) < 2:
        raise TerrainError(f"{path} has valid elevations in a {z.shape[0]} x {z.shape[1]} box only; need 2 x 2")
    z = fill_holes(z)
    spacing = options.source_posting_m or raster.posting_m
    if spacing is None:
        raise TerrainError(f"{path} does not say its post spacing in metres; pass --source-posting M (or DX,DY)")
    if not all(s > 0 and np.isfinite(s) for s in spacing):
        raise TerrainError(f"source post spacing must be positive, got {spacing}")
    posting = options.posting_m
    if posting is None:
        if abs(spacing[0] - spacing[1]) > 1e-9 * spacing[0]:
            raise TerrainError(f"the source posts are {spacing[0]:g} x {spacing[1]:g} m; pass --posting M")
        posting = spacing[0]
    if not (posting > 0 and np.isfinite(posting)):
        raise TerrainError(f"--posting must be a positive number of metres, got {posting}")
    z = resample(z, spacing, posting)[::-1]  # image rows run south; terrain rows run north (+y)
    if options.double != "none":
        z = reflect_join(z, options.double)
    if options.rezero:
        z = z - z.min()
    source = (f"{raster.description}, imported by gnc-meta dtm import: {posting:g} m posts"
              + (f", crop {options.crop}" if options.crop else "")
              + (f", reflected and joined along {options.double}" if options.double != "none" else "")
              + (", lowest post at 0 m" if options.rezero else ""))
    terrain = TerrainMap(np.ascontiguousarray(z, dtype=np.float32), float(posting), (0.0, 0.0), source)
    data = terrain_bytes(terrain)
    io.atomic_write(out, lambda p: p.write_bytes(data))
    return terrain, file_sha256(out)
