"""Experiment 6's command: `gnc-meta shape import` (`run exp6` comes from the registry).
Imported at the end of gnc_meta.cli, whose app it extends."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from gnc_meta.cli.common import console, user_errors

commands = typer.Typer()
shape_app = typer.Typer(help="Shape models for experiment 6 (LIDAR over an asteroid mesh).", no_args_is_help=True)
commands.add_typer(shape_app, name="shape")


@shape_app.command("import")
@user_errors
def shape_import(
    path: Path = typer.Argument(..., help="Shape model file: OBJ, PLY, STL, OFF, or a PDS .tab shape table "
                                "(OBJ syntax)."),
    name: Optional[str] = typer.Option(None, "--name", help="Name of the imported model (default: the file's stem)."),
    units: str = typer.Option("auto", "--units", help="Units of the file: km, m, or auto (the one that gives a mean "
                              "radius closest to --radius-m)."),
    radius_m: float = typer.Option(245.0, "--radius-m", help="The body's stated mean radius [m] (Bennu: 245); a "
                                   "model more than 25 % away from it is refused as being in the wrong units."),
    max_edge_m: Optional[float] = typer.Option(None, "--max-edge-m", help="Resample: split facets until every edge "
                                               "is at most this long [m] (the paper: 5 m facets)."),
    out_dir: Path = typer.Option(Path("data/shapes"), "--out-dir", help="Where NAME.obj (metres) and NAME.json go."),
    force: bool = typer.Option(False, "--force", help="Replace an imported model of the same name."),
):
    """Check a shape model (readable, watertight, units, a surface at the pole), convert it to
    metres, optionally resample it, and write NAME.obj with NAME.json (source, units, sha256).
    Prints the MeshSurface an experiment spec names to fly over it."""
    from gnc_meta.world.shapes import import_shape

    imported = import_shape(path, out_dir, name, units.strip().lower(), radius_m, max_edge_m, force)
    r = imported.record
    console.print(f"{r['source']} ({r['source_units']}): {r['facets']:,} facets, mean radius "
                  f"{r['mean_radius_m']:.1f} m, mean edge {r['edge_m']['mean']:.1f} m, watertight", highlight=False)
    console.print(f"wrote {imported.path} (sha256 {r['sha256']}) and {imported.path.with_suffix('.json')}",
                  highlight=False)
    console.print(imported.surface_line(), markup=False, highlight=False)

