"""The project's terrain file: a height field (DTM) on a regular grid, and its checks.

A terrain file is an .npz (a zip of .npy arrays, written with fixed timestamps so the
same map gives the same bytes) holding

    elevation   (ny, nx) any numeric dtype; metres = offset_m + scale_m * elevation
    scale_m, offset_m, posting_m   scalars [m]
    origin_m    (2,) DTM-frame (x, y) of post [0, 0] [m]; post [i, j] is at
                (x0 + j * posting, y0 + i * posting): rows run along +y, columns along +x
    source      a line saying where the map came from

Surfaces (gnc_meta.sim.heightfield) name a terrain by path and sha256 of the file's
bytes; `read_terrain` refuses a missing, truncated, no-data or mismatched file with one
line (a UserError). `gnc-meta dtm import` (gnc_meta.world.dtm) writes these files.
"""

from __future__ import annotations

import hashlib
import io as _io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnc_meta.common.errors import UserError

REPO_ROOT = Path(__file__).resolve().parents[2]  # relative terrain paths start here (data/dtm/)
ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed member timestamps: same map, same bytes
KEYS = ("elevation", "scale_m", "offset_m", "posting_m", "origin_m", "source")


class TerrainError(UserError, ValueError):
    pass


@dataclass(frozen=True, eq=False)
class TerrainMap:
    """A DTM: elevations [m] on posts `posting_m` apart, post [0, 0] at `origin_m`."""

    elevation_m: np.ndarray  # (ny, nx) float32 [m], finite
    posting_m: float
    origin_m: tuple[float, float] = (0.0, 0.0)
    source: str = ""

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the posts [m]."""
        ny, nx = self.elevation_m.shape
        x0, y0 = self.origin_m
        return (x0, x0 + (nx - 1) * self.posting_m, y0, y0 + (ny - 1) * self.posting_m)

    def covers(self, region: tuple[float, float, float, float]) -> bool:
        x0, x1, y0, y1 = self.extent_m
        return x0 <= region[0] and region[1] <= x1 and y0 <= region[2] and region[3] <= y1

    def elevation_at(self, x: float, y: float) -> float:
        """Elevation of the nearest post to (x, y) [m]."""
        j = round((x - self.origin_m[0]) / self.posting_m)
        i = round((y - self.origin_m[1]) / self.posting_m)
        return float(self.elevation_m[i, j])


def resolve(path: str | Path) -> Path:
    """A terrain path: absolute as given, relative to the repository root otherwise."""
    path = Path(path)
    return path if path.is_absolute() else REPO_ROOT / path


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def terrain_bytes(terrain: TerrainMap, raw: np.ndarray | None = None, scale_m: float = 1.0,
                  offset_m: float = 0.0) -> bytes:
    """The terrain file's bytes; `raw` (with scale and offset) stores quantised elevations."""
    arrays = {"elevation": terrain.elevation_m.astype(np.float32) if raw is None else raw,
              "scale_m": np.float64(scale_m), "offset_m": np.float64(offset_m),
              "posting_m": np.float64(terrain.posting_m), "origin_m": np.array(terrain.origin_m, np.float64),
              "source": np.array(terrain.source)}
    buffer = _io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for key in KEYS:
            member = _io.BytesIO()
            np.save(member, arrays[key], allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, member.getvalue(), compresslevel=9)
    return buffer.getvalue()


def read_terrain(path: str | Path, sha256: str | None = None) -> TerrainMap:
    """The terrain in `path`; with `sha256`, the file must have exactly that hash."""
    full = resolve(path)
    if not full.is_file():
        raise TerrainError(f"terrain file {full} does not exist; restore it (git checkout {path}) or write one "
                           "with gnc-meta dtm import FILE")
    actual = file_sha256(full)
    if sha256 is not None and actual != sha256:
        raise TerrainError(f"terrain file {full} has sha256 {actual[:12]}..., not the {sha256[:12]}... its "
                           "experiment and policies were made with; restore that file (git checkout) or retrain")
    try:
        with np.load(full, allow_pickle=False) as data:
            missing = [k for k in KEYS if k not in data.files]
            if missing:
                raise TerrainError(f"terrain file {full} lacks {', '.join(missing)}; write it with gnc-meta dtm import")
            raw = data["elevation"]
            elevation = (float(data["offset_m"]) + float(data["scale_m"]) * raw.astype(np.float64)).astype(np.float32)
            posting, origin, source = float(data["posting_m"]), tuple(float(v) for v in data["origin_m"]), str(data["source"])
    except TerrainError:
        raise
    except Exception as exc:  # truncated or not a zip (BadZipFile, EOFError, ValueError ...)
        raise TerrainError(f"cannot read terrain file {full} ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                           "it is truncated or not a terrain file: restore it or import it again") from None
    if elevation.ndim != 2 or min(elevation.shape) < 2:
        raise TerrainError(f"terrain file {full} holds a {elevation.shape} array, not a 2-D map of at least 2 x 2 posts")
    if not np.isfinite(elevation).all():
        raise TerrainError(f"terrain file {full} has no-data (NaN) cells; import it with gnc-meta dtm import, "
                           "which fills them")
    if not (posting > 0 and np.isfinite(posting)):
        raise TerrainError(f"terrain file {full} has posting {posting} m; it must be a positive number")
    return TerrainMap(elevation, posting, origin, source)
