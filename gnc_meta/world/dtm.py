"""Terrain for experiment 3: importing real DTMs and the project's default map.

`import_dtm` reads a PDS3 .IMG DTM with its label (HiRISE's format: `pvl` reads the
label, numpy the raster), a GeoTIFF (through rasterio, when installed) or a .npy /
.npz array; turns no-data values into holes and fills them from their neighbours;
crops and resamples to a posting; applies the paper's reflect-and-join doubling
("we doubled the map size by reflecting the map and joining it with original map");
and writes the project's terrain file (gnc_meta.sim.terrain) with its sha256.

The default map the exp3 experiments use, generated from a seed, is
gnc_meta.sim.default_terrain (below the experiments, so that a variant can generate one); its
names are importable from here too.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnc_meta.common import io
from gnc_meta.sim.default_terrain import (  # noqa: F401  (the default map lives below the experiments)
    DEFAULT, DEFAULT_PATH, GENERATED_DIR, DefaultTerrain, generate_default, reflect_join, generated_map, target_hill,
    write_default)
from gnc_meta.sim.terrain import TerrainError, TerrainMap, file_sha256, terrain_bytes

PDS_MISSING_BITS = 0xFF7FFFFB  # HiRISE DTM MISSING_CONSTANT (float32 bits, about -3.4e38)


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
