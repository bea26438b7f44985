"""Experiment 3's commands: `gnc-meta dtm import|default` and `gnc-meta altimeter-accuracy`
(`gnc-meta run exp3 ...` comes from the registry, like every experiment's). Imported at the end of gnc_meta.cli, whose app it extends."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table as RichTable

from gnc_meta import experiments
from gnc_meta.cli.common import RESULTS_DIR, check_seed, console, positive, user_errors
from gnc_meta.common.errors import UserError

commands = typer.Typer()
dtm_app = typer.Typer(help="Terrain maps (DTMs) for experiment 3's radar altimeters.", no_args_is_help=True)
commands.add_typer(dtm_app, name="dtm")


def _pair(text: Optional[str], name: str, count: int, kind=float):
    """'A,B,...' -> a tuple of `count` numbers (a single number is repeated when count is 2)."""
    if text is None:
        return None
    wanted = f"{name} must be {'one number or ' if count == 2 else ''}{count} comma-separated numbers"
    try:
        values = tuple(kind(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{wanted}, got {text!r}") from None
    if len(values) == 1 and count == 2:
        values = values * 2
    if len(values) != count:
        raise UserError(f"{wanted}, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise UserError(f"{name} must be finite numbers, got {text!r}")
    return values


@dtm_app.command("import")
@user_errors
def dtm_import(
    file: Path = typer.Argument(..., help="A PDS3 .IMG DTM (label attached or a .LBL beside it), a GeoTIFF "
                                "(needs rasterio) or a .npy / .npz elevation array."),
    out: Optional[Path] = typer.Option(None, "--out", help="Terrain file to write (default: data/dtm/<name>.npz)."),
    posting: Optional[float] = typer.Option(None, "--posting", help="Post spacing of the written map [m] "
                                            "(default: the source's)."),
    source_posting: Optional[str] = typer.Option(None, "--source-posting", help="The source's post spacing "
                                                 "[m], M or DX,DY, where the file does not say it (.npy/.npz)."),
    nodata: Optional[float] = typer.Option(None, "--nodata", help="An extra no-data value (the label's and "
                                           "GeoTIFF's are always used; NaN always is)."),
    crop: Optional[str] = typer.Option(None, "--crop", help="ROW0,COL0,ROWS,COLS in source pixels."),
    double: str = typer.Option("x", "--double", help="Reflect-and-join doubling (the paper's): x, y or none."),
    keep_datum: bool = typer.Option(False, "--keep-datum", help="Keep the source's elevations (default: shift "
                                    "so the lowest post is at 0 m, like the paper's 0 to 380 m map)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing terrain file."),
):
    """Import a real DTM: no-data filled from neighbours, cropped, resampled, doubled by
    reflection, written as the project's terrain file; prints its sha256."""
    from gnc_meta.world.dtm import ImportOptions, import_dtm

    out = out or Path("data/dtm") / f"{file.stem}.npz"
    if out.exists() and not force:
        raise UserError(f"{out} exists; pass --force to overwrite it or --out PATH")
    if double not in ("x", "y", "none"):
        raise UserError(f"--double must be x, y or none, got {double!r}")
    options = ImportOptions(posting_m=posting, source_posting_m=_pair(source_posting, "--source-posting", 2),
                            nodata=nodata, crop=_pair(crop, "--crop", 4, int), double=double, rezero=not keep_datum)
    terrain, sha = import_dtm(file, out, options)
    x0, x1, y0, y1 = terrain.extent_m
    e = terrain.elevation_m
    console.print(f"wrote {out}: {e.shape[0]} x {e.shape[1]} posts at {terrain.posting_m:g} m "
                  f"(x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m), elevations {e.min():.1f} to {e.max():.1f} m\n"
                  f"sha256 {sha}", highlight=False)


@dtm_app.command("default")
@user_errors
def dtm_default(
    out: Path = typer.Option(Path("data/dtm/exp3-default.npz"), "--out", help="Where to write it."),
):
    """Write the default exp3 terrain (seeded, deterministic: the committed file's bytes)."""
    from gnc_meta.world.dtm import write_default

    sha = write_default(out)
    console.print(f"wrote {out}\nsha256 {sha}", highlight=False)


@commands.command("altimeter-accuracy")
@user_errors
def altimeter_accuracy(
    experiment: str = typer.Option("exp3", "--experiment", help="Experiment whose terrain to use (a variant too: "
                                   "exp3@dtm_seed=1; its results go to altimeter-accuracy@dtm_seed=1/)."),
    rays: int = typer.Option(10_000, "--rays", help="Random beams per elevation (the paper: 10,000)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the random beams."),
    max_offset: Optional[float] = typer.Option(None, "--max-offset-m", help="Draw each lander within this horizontal "
                                               "distance [m] of its ground point (default: anywhere on the map, the "
                                               "paper's text); results go to altimeter-accuracy@max_offset_m=D/."),
    results_dir: Path = RESULTS_DIR,
):
    """The paper's altimeter-error table: fast plane-stack model minus the exact ray cast, for
    beams from 500, 600, 700 and 800 m (DTM frame) to random map points; ours beside the paper's.
    Writes RESULTS_DIR/altimeter-accuracy/table.csv, table.tex and manifest.json."""
    import time

    from gnc_meta.common.io import to_jsonable
    from gnc_meta.sim.surfaces import HeightField
    from gnc_meta.world import altimeter_accuracy as acc

    positive("--rays", rays)
    check_seed(seed)
    if max_offset is not None and not 0 < max_offset < float("inf"):
        raise UserError(f"--max-offset-m must be a positive number of metres, got {max_offset:g}")
    spec = experiments.get_variant(experiment)
    terrain = getattr(spec.sim.observation, "surface", None)
    if not isinstance(terrain, HeightField):
        raise UserError(f"{experiment} has no terrain map; use an experiment 3 variant (exp3, exp3-pointing, ...)")
    start = time.perf_counter()
    frame = acc.accuracy(terrain, rays, seed, max_offset)
    wall = time.perf_counter() - start
    out = acc.save(frame, results_dir, {"experiment": experiment, "rays": rays, "seed": seed,
                                        "max_offset_m": max_offset, "terrain": to_jsonable(terrain)},
                   wall, acc.out_name(max_offset, spec.name.partition("@")[2]))
    where = "anywhere on the map" if max_offset is None else f"within {max_offset:g} m of their ground points"
    table = RichTable(title=f"{acc.CAPTION}\n[dim]ours ({rays:,} beams per elevation, landers {where}) | paper[/]")
    for column in ("elevation", "mean", "std", "max", "miss %", "wrong %"):
        table.add_column(column, justify="right")
    for column in ("paper mean", "paper std", "paper max", "paper miss %"):
        table.add_column(column, justify="right", style="cyan")
    for _, row in frame.iterrows():
        table.add_row(f"{row.elevation_m:.0f}", f"{row.mean_m:.0f}", f"{row.std_m:.0f}", f"{row.max_m:.0f}",
                      f"{row.miss_pct:.1f}", f"{row.wrong_pct:.1f}", *(f"{row[c]:g}" for c in (
                          "paper_mean_m", "paper_std_m", "paper_max_m", "paper_miss_pct")))
    console.print(table)
    console.print(f"[dim]miss %: the fast model fell back to the middle plane; wrong %: |error| > "
                  f"{acc.WRONG_M:g} m. {wall:.1f} s[/]\nwrote {out}", highlight=False)

