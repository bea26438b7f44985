"""Terrain import (PDS3, .npy, .npz, GeoTIFF), the default exp3 map, and bad terrain files.

The real maps in tests/data/dtm/ (PROVENANCE.md there): a HiRISE DTM crop (Mars) as .npy and
as a PDS3 .IMG with an attached label, and matplotlib's Earth DEM sample (.npz)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_helpers import assert_ok, assert_user_error, invoke

from gnc_meta import experiments
from gnc_meta.sim import default_terrain
from gnc_meta.experiments import exp3
from gnc_meta.sim.surfaces import HeightField
from gnc_meta.experiments.variants import BadVariant
from gnc_meta.sim.terrain import TerrainError, TerrainMap, file_sha256, read_terrain, resolve, terrain_bytes
from gnc_meta.world import dtm as tr

DATA = Path(__file__).parent / "data" / "dtm"
MARS = DATA / "mars_dtm.npy"
MARS_PDS = DATA / "mars_dtm_crop.IMG"
EARTH = DATA / "jacksboro_fault_dem.npz"


def test_pds3_image_reads_like_the_array_it_was_written_from():
    raster = tr.read_pds(MARS_PDS)
    source = np.load(MARS)
    assert raster.posting_m == (1.01, 1.01)
    assert np.isnan(raster.elevation[:, :3]).all() and np.isnan(raster.elevation[60, 40])  # MISSING_CONSTANT
    keep = np.isfinite(raster.elevation)
    assert keep.sum() == source.size - 3 * 120 - 1
    np.testing.assert_array_equal(raster.elevation[keep], source.astype(np.float64)[keep])


def test_import_pds3_fills_crops_resamples_and_doubles(tmp_path):
    out = tmp_path / "mars.npz"
    terrain, sha = tr.import_dtm(MARS_PDS, out, tr.ImportOptions(posting_m=1.0, double="x"))
    assert sha == file_sha256(out)
    # 67 valid columns of 1.01 m posts -> 67 posts of 1 m, doubled to 133; 120 rows -> 121 posts.
    assert terrain.elevation_m.shape == (121, 133) and terrain.posting_m == 1.0
    np.testing.assert_array_equal(terrain.elevation_m[:, :67], terrain.elevation_m[:, 66:][:, ::-1])  # mirrored
    assert terrain.elevation_m.min() == 0.0  # re-zeroed
    assert np.ptp(terrain.elevation_m) == pytest.approx(np.ptp(np.load(MARS)[:, 3:]), abs=0.5)
    again = read_terrain(out, sha)
    np.testing.assert_array_equal(again.elevation_m, terrain.elevation_m)
    assert "PDS3" in again.source


def test_import_is_deterministic_and_npy_matches_the_pds_path(tmp_path):
    a, sha_a = tr.import_dtm(MARS, tmp_path / "a.npz", tr.ImportOptions(source_posting_m=(1.01, 1.01), posting_m=1.0,
                                                                        crop=(0, 3, 120, 67)))
    b, sha_b = tr.import_dtm(MARS, tmp_path / "b.npz", tr.ImportOptions(source_posting_m=(1.01, 1.01), posting_m=1.0,
                                                                        crop=(0, 3, 120, 67)))
    assert sha_a == sha_b  # same map, same bytes
    pds, _ = tr.import_dtm(MARS_PDS, tmp_path / "p.npz", tr.ImportOptions(posting_m=1.0))
    # The PDS fixture has one more hole (row 60, col 40), filled from its neighbours: it touches
    # the 4 resampled posts around it, twice after the doubling.
    diff = np.abs(pds.elevation_m - a.elevation_m)
    assert (diff > 1e-4).sum() <= 8 and diff.max() < 2.0


def test_import_earth_dem_npz_along_y_without_rezeroing(tmp_path):
    terrain, _ = tr.import_dtm(EARTH, tmp_path / "earth.npz", tr.ImportOptions(
        source_posting_m=(74.5, 92.5), posting_m=100.0, double="y", rezero=False))
    z = terrain.elevation_m
    assert z.shape[0] % 2 == 1 and z.shape[1] == int(402 * 74.5 / 100) + 1
    assert 236.0 <= z.min() and z.max() <= 1076.0  # metres as stored
    half = z.shape[0] // 2
    np.testing.assert_array_equal(z[:half + 1], z[half:][::-1])


def test_fill_holes_and_resample():
    z = np.arange(16, dtype=np.float64).reshape(4, 4)
    holed = z.copy()
    holed[1, 1] = holed[2, 2] = np.nan
    filled = tr.fill_holes(holed)
    assert np.isfinite(filled).all() and filled[0, 0] == 0.0
    assert 0 < filled[1, 1] < 15
    plane = np.add.outer(2.0 * np.arange(5), 3.0 * np.arange(7))  # z = 3 x + 2 y on 1 m posts
    out = tr.resample(plane, (1.0, 1.0), 0.5)
    assert out.shape == (9, 13)
    np.testing.assert_allclose(out, np.add.outer(np.arange(9) * 1.0, np.arange(13) * 1.5))  # bilinear: exact


@pytest.mark.parametrize("args, needles", [
    (["missing.npy"], ["no such file"]),
    ([str(MARS)], ["post spacing", "--source-posting"]),
    ([str(MARS), "--source-posting", "1.01", "--crop", "0,0,500,10"], ["--crop"]),
    ([str(MARS), "--source-posting", "1.01", "--posting", "500"], ["smaller than"]),
    ([str(MARS), "--source-posting", "abc"], ["--source-posting", "one number or 2"]),
    ([str(MARS), "--source-posting", "inf"], ["--source-posting", "finite"]),
    ([str(MARS), "--source-posting", "1.01", "--posting", "1e-6"], ["coarser --posting"]),  # refused, not built
    ([str(MARS), "--source-posting", "1.01", "--double", "z"], ["--double"]),
    ([str(DATA / "make_pds_fixture.py")], ["unknown DTM format"]),
])
def test_import_bad_input(tmp_path, args, needles):
    out = tmp_path / "out.npz"
    assert_user_error(invoke("dtm", "import", *args, "--out", out), *needles)
    assert not out.exists()


def test_import_refuses_all_nodata_and_truncated_files(tmp_path):
    empty = tmp_path / "empty.npy"
    np.save(empty, np.full((10, 10), np.nan))
    assert_user_error(invoke("dtm", "import", empty, "--source-posting", "1", "--out", tmp_path / "o.npz"), "no-data")
    cut = tmp_path / "cut.IMG"
    cut.write_bytes(MARS_PDS.read_bytes()[:20_000])
    assert_user_error(invoke("dtm", "import", cut, "--out", tmp_path / "o.npz"), "truncated")
    short = tmp_path / "short.npy"
    short.write_bytes(MARS.read_bytes()[:1000])
    assert_user_error(invoke("dtm", "import", short, "--source-posting", "1", "--out", tmp_path / "o.npz"),
                      "truncated")
    assert not (tmp_path / "o.npz").exists()


def test_import_cli_writes_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "mars.npz"
    result = assert_ok(invoke("dtm", "import", MARS_PDS, "--posting", "1", "--out", out))
    assert file_sha256(out) in result.output
    assert_user_error(invoke("dtm", "import", MARS_PDS, "--out", out), "exists", "--force")


def test_geotiff_needs_rasterio(tmp_path):
    tif = tmp_path / "map.tif"
    tif.write_bytes(b"II*\x00")
    try:
        import rasterio  # noqa: F401
    except ImportError:
        assert_user_error(invoke("dtm", "import", tif, "--out", tmp_path / "o.npz"), "rasterio", "pip install")
    else:
        assert_user_error(invoke("dtm", "import", tif, "--out", tmp_path / "o.npz"), "GeoTIFF")


# ----- the default map -----------------------------------------------------------

@pytest.fixture(scope="module")
def default():
    return read_terrain(exp3.TERRAIN_PATH, exp3.TERRAIN_SHA256)


def test_default_terrain_is_the_papers_shape(default):
    p = tr.DEFAULT
    z = default.elevation_m
    assert default.posting_m == p.posting_m and z.shape == (1601, 1601)
    assert default.extent_m == (0.0, 8000.0, 0.0, 8000.0)  # 8 km x 8 km after doubling
    assert z.min() == 0.0 and z.max() == pytest.approx(380.0)  # "elevations range from 0 to 380m"
    # REFERENCE: 323.28 m under the target (the authors' map), on a hill whose 350 m top is near it.
    assert default.elevation_at(*p.target_xy_m) == pytest.approx(p.target_ground_m, abs=1e-4)
    assert p.target_ground_m == 323.3 and p.hill_top_m == 350.0 and p.target_xy_m == (4000.0, 4000.0)
    hx, hy = p.hill_top_xy_m
    assert 0 < np.hypot(hx - 4000.0, hy - 4000.0) <= 500.0  # near the target, not under it
    near = z[round((hy - 1000) / p.posting_m):round((hy + 1000) / p.posting_m) + 1,
             round((hx - 1000) / p.posting_m):round((hx + 1000) / p.posting_m) + 1]
    assert default.elevation_at(hx, hy) == pytest.approx(350.0) and near.max() == pytest.approx(350.0)  # its top
    assert default.elevation_at(4000.0, 1000.0) == pytest.approx(exp3.SOUTH_GROUND_M, abs=1e-4)
    np.testing.assert_array_equal(z[:, :801], z[:, 800:][:, ::-1])  # reflected and joined along x
    for spec in exp3.EXPERIMENTS:
        assert default.covers(spec.sim.observation.surface.cover_m)
    # The southern site is smoother (the paper: performance degrades there).
    rough = [np.abs(np.diff(z[i - 100:i + 100, 700:900], axis=1)).mean() for i in (200, 800)]
    assert rough[0] < 0.7 * rough[1]


def test_every_target_is_above_its_terrain():
    """Each registered experiment over a terrain map: its target above the ground under it
    (REFERENCE: every target must be above its terrain)."""
    over_terrain = [spec for spec in experiments.REGISTRY.values()
                    if isinstance(getattr(spec.sim.observation, "surface", None), HeightField)]
    assert len(over_terrain) >= 5
    maps = {}
    for spec in over_terrain:
        surface = spec.sim.observation.surface
        key = (surface.path, surface.sha256)
        if key not in maps:
            maps[key] = read_terrain(surface.path, surface.sha256)
        x, y, z = surface.target_m
        assert z > maps[key].elevation_at(x, y), spec.name
    for name in ("exp3-pointing", "exp3-pointing-south"):  # as high above the ground as the authors' (6.7 m)
        surface = experiments.get(name).sim.observation.surface
        x, y, z = surface.target_m
        ground = maps[(surface.path, surface.sha256)].elevation_at(x, y)
        assert z - ground == pytest.approx(exp3.POINTING_CLEARANCE_M, abs=1e-3), name


def test_default_terrain_regenerates_the_committed_file(default, tmp_path):
    out = tmp_path / "default.npz"
    sha = tr.write_default(out)
    if sha != exp3.TERRAIN_SHA256:  # another BLAS or libm may round a post the other way
        regenerated = read_terrain(out).elevation_m
        assert np.abs(regenerated - default.elevation_m).max() <= tr.DEFAULT.quantum_m + 1e-6
        assert (regenerated != default.elevation_m).mean() < 1e-4


def test_a_moved_seam_mirrors_the_map_there_and_keeps_the_target_site(default):
    """exp3@dtm_seam_x_m=5250: the default map's doubling about x = 5,250 m (10,500 m wide), the
    same ground under the target and hill top, and the file written again when it differs."""
    spec = experiments.get_variant("exp3@dtm_seam_x_m=5250")
    surface = spec.sim.observation.surface
    moved = read_terrain(surface.path, surface.sha256)
    z, post = moved.elevation_m, tr.DEFAULT.posting_m
    seam = round(5250 / post)
    assert moved.extent_m == (0.0, 10500.0, 0.0, 8000.0) and z.min() == 0.0 and z.max() == pytest.approx(380.0, abs=0.11)
    np.testing.assert_array_equal(z[:, :seam + 1], z[:, seam:][:, ::-1])
    assert not np.array_equal(z[:, 700:801], z[:, 800:901][:, ::-1])  # no mirror at the target any more
    assert moved.elevation_at(4000.0, 4000.0) == pytest.approx(323.3, abs=1e-4)
    assert moved.elevation_at(*tr.DEFAULT.hill_top_xy_m) == pytest.approx(350.0)
    west = np.abs(z[:, :700] - default.elevation_m[:, :700])
    assert np.median(west) < 10.0  # the same relief west of the target, rescaled
    assert surface.target_m[2] > moved.elevation_at(*surface.target_m[:2]) and moved.covers(surface.cover_m)
    full = resolve(surface.path)
    full.write_bytes(b"not a map")
    default_terrain._generated.cache_clear()  # generate it again, as a new process would
    assert tr.generated_map(seam_x_m=5250.0) == (surface.path, surface.sha256) and file_sha256(full) == surface.sha256
    for bad in ("3000", "9000", "nan"):
        with pytest.raises(BadVariant, match="from 4,000 to 8,000 m"):
            experiments.get_variant(f"exp3@dtm_seam_x_m={bad}")


def test_another_map_seed_draws_other_relief_about_the_same_target_site(default):
    """exp3@dtm_seed=1: other hills and texture, the same valley-and-hill recipe, the same ground
    under the target and hill top; one generated map a variant; whole seeds only."""
    spec = experiments.get_variant("exp3@dtm_seed=1")
    surface = spec.sim.observation.surface
    other = read_terrain(surface.path, surface.sha256)
    assert surface.path != tr.DEFAULT_PATH and other.extent_m == default.extent_m
    assert np.median(np.abs(other.elevation_m - default.elevation_m)) > 10.0  # another relief
    assert other.elevation_at(4000.0, 4000.0) == pytest.approx(323.3, abs=1e-4)
    assert other.elevation_at(*tr.DEFAULT.hill_top_xy_m) == pytest.approx(350.0)
    assert surface.target_m[2] > other.elevation_at(*surface.target_m[:2]) and other.covers(surface.cover_m)
    with pytest.raises(BadVariant, match="whole number"):
        experiments.get_variant("exp3@dtm_seed=1.5")


def test_map_options_combine_in_any_order_and_a_tilt_ramps_the_relief(default):
    """exp3@dtm_seed=1,dtm_tilt_y=30 is one map, whatever the order of its options; the tilt makes
    the ground rise northwards (a plane fit's y slope) and keeps 323.3 m under the target; an
    east-west tilt makes it rise eastwards where the descents fly, westwards in the mirror image."""
    one = experiments.get_variant("exp3@dtm_seed=1,dtm_tilt_y=30").sim.observation.surface
    other = experiments.get_variant("exp3@dtm_tilt_y=30,dtm_seed=1").sim.observation.surface
    plain = experiments.get_variant("exp3@dtm_seed=1").sim.observation.surface
    assert (one.path, one.sha256) == (other.path, other.sha256) and one.sha256 != plain.sha256

    def y_slope(surface):  # m per m, over the descents' half map east of the target
        z = read_terrain(surface.path, surface.sha256).elevation_m[400:1200:8, 800:1300:8].astype(float)
        return np.polyfit(np.arange(z.shape[0]) * 40.0, z.mean(axis=1), 1)[0]

    tilted = read_terrain(one.path, one.sha256)
    assert y_slope(one) - y_slope(plain) > 0.01 and tilted.elevation_at(4000.0, 4000.0) == pytest.approx(323.3, abs=1e-4)
    assert experiments.get_variant("exp3@dtm_tilt_y=0").sim.observation.surface.path == tr.DEFAULT_PATH

    def x_slope(surface, columns):  # m per m, along x over the given columns of the descents' rows
        z = read_terrain(surface.path, surface.sha256).elevation_m[400:1200:8, columns].astype(float)
        return np.polyfit(np.arange(z.shape[1]) * 5.0 * columns.step, z.mean(axis=0), 1)[0]

    # An east-west tilt is the slope east of the seam (where the descents fly), the opposite west of it.
    east, west = slice(800, 1300, 8), slice(300, 800, 8)
    rising = experiments.get_variant("exp3@dtm_seed=1,dtm_tilt_x=60").sim.observation.surface
    assert x_slope(rising, east) - x_slope(plain, east) > 0.01 and x_slope(rising, west) - x_slope(plain, west) < -0.01
    assert read_terrain(rising.path, rising.sha256).elevation_at(4000.0, 4000.0) == pytest.approx(323.3, abs=1e-4)



def test_a_real_relief_replaces_the_drawn_one_about_the_same_target_site(default, tmp_path, monkeypatch):
    """exp3@dtm_relief=NAME: the committed real relief (sha256 checked), rescaled to 0 to 380 m,
    with the same hill about the target; it replaces the drawn relief, so a map seed is refused."""
    for name in default_terrain.RELIEFS:
        surface = experiments.get_variant(f"exp3@dtm_relief={name}").sim.observation.surface
        real = read_terrain(surface.path, surface.sha256)
        assert np.median(np.abs(real.elevation_m - default.elevation_m)) > 10.0
        assert real.elevation_at(4000.0, 4000.0) == pytest.approx(323.3, abs=1e-4)
        assert real.elevation_at(*tr.DEFAULT.hill_top_xy_m) == pytest.approx(350.0)
        assert real.elevation_m.min() == 0.0 and real.elevation_m.max() <= 380.0 and real.covers(surface.cover_m)
        # the hill raises the relief's own ground under the target by at most 20 m (the crop rule)
        params = tr.DefaultTerrain(relief=name)
        x, y = np.arange(801) * 5.0, np.arange(1601) * 5.0
        z = default_terrain.real_relief(params, x, y)
        assert 303.3 <= 380.0 * (z[800, 800] - z.min()) / (z.max() - z.min()) < 323.3
    with pytest.raises(BadVariant, match="draw the relief that dtm_relief replaces"):
        experiments.get_variant("exp3@dtm_relief=jacksboro,dtm_seed=3")
    with pytest.raises(BadVariant, match="must be one of"):
        experiments.get_variant("exp3@dtm_relief=moon")
    path, sha, posting, key = default_terrain.RELIEFS["jacksboro"]
    changed = tmp_path / "relief.npz"
    changed.write_bytes(resolve(path).read_bytes()[:-1] + b"x")
    monkeypatch.setitem(default_terrain.RELIEFS, "jacksboro", (str(changed), sha, posting, key))
    with pytest.raises(TerrainError, match="not the committed file"):
        default_terrain.real_relief(tr.DefaultTerrain(relief="jacksboro"), np.arange(11) * 5.0, np.arange(11) * 5.0)


def test_a_texture_seed_lays_another_maps_texture_over_these_hills():
    """exp3@dtm_texture_seed=S: the sinusoids of the map dtm_seed=S draws, over this map's
    valley and hills; its own seed as the texture seed gives its own map."""
    def relief(**fields):
        params = tr.DefaultTerrain(**fields)
        x, y = np.arange(0, 4001, 40.0), np.arange(0, 8001, 40.0)
        X, Y = np.meshgrid(x, y)
        return default_terrain.drawn_relief(params, x, y, X, Y)

    own, ours, theirs = relief(seed=1), relief(), relief(texture_seed=1)
    np.testing.assert_array_equal(relief(seed=1, texture_seed=1), own)
    valley_hills = relief(waves=0)  # the recipe without its texture
    np.testing.assert_allclose(theirs - valley_hills, own - relief(seed=1, waves=0), atol=1e-9)  # map 1's texture
    assert np.abs(theirs - ours).mean() > 1.0
    assert experiments.get_variant("exp3@dtm_texture_seed=1").sim.observation.surface.path.endswith("texture-1.npz")


def test_a_generated_map_that_buries_the_target_is_refused():
    """A map option that would put the ground above a variant's target is one clear error."""
    with pytest.raises(BadVariant, match=r"ground under the target \(.* m\) is above the target \(169 m\)"):
        experiments.get_variant("exp3-pointing-south@dtm_tilt_y=-100")


# ----- bad terrain files where an experiment reads them --------------------------

def small_terrain(path: Path, posting=100.0, size_m=8000.0, value=150.0) -> str:
    n = int(size_m / posting) + 1
    z = np.full((n, n), value, np.float32)
    z[0, 0], z[-1, -1] = 0.0, 380.0
    path.write_bytes(terrain_bytes(TerrainMap(z, posting, (0.0, 0.0), "test")))
    return file_sha256(path)


def test_read_terrain_refuses_bad_files(tmp_path):
    good = tmp_path / "good.npz"
    sha = small_terrain(good)
    assert read_terrain(good, sha).elevation_m.shape == (81, 81)
    with pytest.raises(TerrainError, match="does not exist"):
        read_terrain(tmp_path / "missing.npz")
    with pytest.raises(TerrainError, match="sha256"):
        read_terrain(good, "0" * 64)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:500])
    with pytest.raises(TerrainError, match="truncated"):
        read_terrain(cut)
    holes = tmp_path / "holes.npz"
    holes.write_bytes(terrain_bytes(TerrainMap(np.full((5, 5), np.nan, np.float32), 1.0)))
    with pytest.raises(TerrainError, match="no-data"):
        read_terrain(holes)


def _pds_with(tmp_path, old: str, new: str) -> Path:
    """The PDS3 fixture with one label line changed (the label re-padded to its 2 records)."""
    data = MARS_PDS.read_bytes()
    label, image = data[:560].decode(), data[560:]
    assert old in label
    label = label.rstrip(" ").replace(old, new).ljust(560)
    path = tmp_path / "bad.IMG"
    path.write_bytes(label.encode() + image)
    return path


@pytest.mark.parametrize("old, new, needles", [
    ("LINES = 120", "LINES = 10**12", ["LINES", "integer"]),
    ("LINES = 120", "LINES = abc", ["LINES", "integer"]),
    ("LINES = 120", "LINES = 1000000000000", ["LINES"]),
    ("LINES = 120", "LINES = 12.5", ["LINES", "integer"]),
    ("LINE_SAMPLES = 70", "LINE_SAMPLES = 0", ["LINE_SAMPLES"]),
    ("LINES = 120", "LINES = 100000", ["truncated"]),  # a plausible count the file does not hold
    ("^IMAGE = 3", "^IMAGE = -3", ["^IMAGE"]),
    ("^IMAGE = 3", "^IMAGE = 0", ["^IMAGE"]),
    ("RECORD_BYTES = 280", "RECORD_BYTES = -280", ["RECORD_BYTES"]),
    ("UNIT = METER", "SCALING_FACTOR = abc", ["SCALING_FACTOR", "number"]),
    ("UNIT = METER", "SCALING_FACTOR = 1e300", ["SCALING_FACTOR"]),
    ("UNIT = METER", "OFFSET = NaN", ["OFFSET"]),
    ("VALID_MINIMUM = -8000.0", "VALID_MINIMUM = abc", ["VALID_MINIMUM"]),
    ("MAP_SCALE = 1.01", "MAP_SCALE = -1.01", ["MAP_SCALE"]),
    ("UNIT = METER", "SCALING_FACTOR = 1e29", ["beyond"]),  # in range, but the heights it gives are not
])
def test_import_refuses_bad_pds_label_numbers(tmp_path, old, new, needles):
    """Issue 37: a label's numbers are parsed and range-checked (one line, exit 2, nothing written)."""
    out = tmp_path / "o.npz"
    assert_user_error(invoke("dtm", "import", _pds_with(tmp_path, old, new), "--out", out), *needles)
    assert not out.exists()


@pytest.mark.parametrize("suffix", [".npy", ".npz"])
@pytest.mark.parametrize("bad", [np.inf, -np.inf, 1e300, -2e5])
def test_import_refuses_infinite_or_absurd_heights(tmp_path, suffix, bad):
    """Issue 37: inf or |h| > 1e5 m heights are refused, not written as an all-NaN or inf map;
    NaN stays the no-data mark (filled from its neighbours)."""
    z = np.load(MARS).astype(np.float64)
    z[5, 7] = bad
    path = tmp_path / f"bad{suffix}"
    np.save(path, z) if suffix == ".npy" else np.savez(path, elevation=z)
    out = tmp_path / "o.npz"
    assert_user_error(invoke("dtm", "import", path, "--source-posting", "1", "--out", out), "beyond", "NaN")
    assert not out.exists()
    z[5, 7] = np.nan
    np.save(tmp_path / "holes.npy", z)
    assert_ok(invoke("dtm", "import", tmp_path / "holes.npy", "--source-posting", "1", "--out", out))
    assert np.isfinite(read_terrain(out).elevation_m).all()
