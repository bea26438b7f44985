"""The paper's Table "Experiment3: Altimeter Error as function of lander elevation" (tab:mm_acc).

"The accuracy was estimated by choosing 10,000 random DTM locations and casting a ray to a
random position at the designated elevation. [...] We then checked what the measurement
model returned from that lander position, with the error being the difference."

For each elevation (DTM frame): 10,000 ground points drawn uniformly over the map (on the
surface), 10,000 lander positions drawn uniformly over the map at that elevation (with
`max_offset_m`: uniformly within that horizontal distance of the ground point, kept on the
map, for beam-like geometry); the beam runs from the lander towards its ground point. Truth is the exact ray cast (which can stop
short of the ground point where terrain hides it); error = fast model - exact, in metres.
mean and std are of the signed error, max of its magnitude; miss % is the share of beams
for which the fast model has a plane meeting point outside the map and returns the range to
the middle plane (our reading: the paper does not define it); wrong % is the share with
|error| > 10 m (the fast model picked another terrain feature), beyond the paper.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pandas as pd
import torch

from gnc_meta.common import io, layout
from gnc_meta.sim.heightfield import HeightFieldSurface
from gnc_meta.sim.surfaces import HeightField

ELEVATIONS_M = (500.0, 600.0, 700.0, 800.0)
# Paper Table tab:mm_acc: elevation -> (mean, std, max [m], miss %).
PAPER = {500.0: (122, 528, 4467, 12), 600.0: (25, 201, 2545, 6), 700.0: (8, 92, 1702, 4), 800.0: (4, 60, 1300, 2)}
WRONG_M = 10.0  # |error| above this: the fast model answered with another terrain feature
OUT_DIR = "altimeter-accuracy"
BYTES_PER_RAY = 1_000  # peak memory per beam, measured: about 0.6 kB (20,000 against 200,000 beams)
CAPTION = "Experiment3: Altimeter Error as function of lander elevation (m)"


def out_name(max_offset_m: float | None, variant_options: str = "") -> str:
    """The results folder: altimeter-accuracy, with the options of an experiment variant (its
    map may differ: dtm_seed=1) and the offset after an @: altimeter-accuracy@dtm_seed=1,max_offset_m=D."""
    options = [o for o in (variant_options, None if max_offset_m is None else f"max_offset_m={max_offset_m:g}") if o]
    return OUT_DIR + ("@" + ",".join(options) if options else "")


def accuracy(terrain: HeightField, rays: int = 10_000, seed: int = 0,
             max_offset_m: float | None = None) -> pd.DataFrame:
    """One row per elevation: ours (mean, std, max, miss %, wrong %) beside the paper's."""
    io.check_memory(rays, BYTES_PER_RAY, "beams per elevation", "use at most about {most:,} --rays")
    spec = replace(terrain, target_m=(0.0, 0.0, 0.0), cover_m=None)  # rays given in the DTM frame
    fast = HeightFieldSurface(replace(spec, model="fast"))
    exact = HeightFieldSurface(replace(spec, model="exact"), terrain=fast.terrain)
    flat = exact.elevations("cpu")
    x0, x1, y0, y1 = fast.terrain.extent_m
    lo = torch.tensor([x0, y0], dtype=torch.float64)
    size = torch.tensor([x1 - x0, y1 - y0], dtype=torch.float64)
    generator = torch.Generator().manual_seed(seed)
    rows = []
    for elevation in ELEVATIONS_M:
        ground_xy = lo + size * torch.rand(rays, 2, generator=generator, dtype=torch.float64)
        lander_xy = lo + size * torch.rand(rays, 2, generator=generator, dtype=torch.float64)
        if max_offset_m is not None:  # uniform in the disc of that radius about the ground point
            u = torch.rand(rays, 2, generator=generator, dtype=torch.float64)
            radius, angle = max_offset_m * u[:, 0].sqrt(), 2 * math.pi * u[:, 1]
            offset = torch.stack([radius * angle.cos(), radius * angle.sin()], dim=1)
            lander_xy = torch.minimum(torch.maximum(ground_xy + offset, lo), lo + size)
        ground = torch.cat([ground_xy, exact.height(flat, ground_xy[:, 0], ground_xy[:, 1])[:, None]], dim=1)
        lander = torch.cat([lander_xy, torch.full((rays, 1), elevation, dtype=torch.float64)], dim=1)
        d = (ground - lander) / (ground - lander).norm(dim=-1, keepdim=True)
        true_range, true_hit = exact.exact(lander, d)
        model_range, _, inside = fast.fast_detail(lander, d)
        error = (model_range - true_range)[true_hit]
        paper = PAPER[elevation]
        rows.append({"elevation_m": elevation, "rays": rays, "exact_hits": int(true_hit.sum()),
                     "mean_m": float(error.mean()), "std_m": float(error.std()), "max_m": float(error.abs().max()),
                     "miss_pct": 100.0 * float((~inside).double().mean()),
                     "wrong_pct": 100.0 * float((error.abs() > WRONG_M).double().mean()),
                     "paper_mean_m": paper[0], "paper_std_m": paper[1], "paper_max_m": paper[2],
                     "paper_miss_pct": paper[3]})
    return pd.DataFrame(rows)


def to_latex(frame: pd.DataFrame) -> str:
    lines = [r"\begin{table}[h]", rf"\caption{{{CAPTION}: ours | paper}}", r"\centering",
             r"\begin{tabular}{l | r r r r r | r r r r}",
             r"Elevation (DTM Frame) & mean (m) & std (m) & max (m) & miss \% & wrong \% & "
             r"paper mean & paper std & paper max & paper miss \% \\", r"\hline"]
    for _, row in frame.iterrows():
        lines.append(f"{row.elevation_m:.0f} & {row.mean_m:.0f} & {row.std_m:.0f} & {row.max_m:.0f} & "
                     f"{row.miss_pct:.1f} & {row.wrong_pct:.1f} & {row.paper_mean_m} & {row.paper_std_m} & "
                     f"{row.paper_max_m} & {row.paper_miss_pct} \\\\")
    lines += [r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def save(frame: pd.DataFrame, results_dir: Path, config: dict, wall_s: float, name: str = OUT_DIR) -> Path:
    """table.csv, table.tex and manifest.json under RESULTS_DIR/<name>/, as one set."""
    out = io.ensure_dir(layout.experiment_dir(results_dir, name))
    csv = frame.to_csv(index=False, float_format="%.6g").encode()
    tex = to_latex(frame).encode()
    tables = {layout.TABLE_CSV_FILE: csv, layout.TABLE_TEX_FILE: tex}
    manifest = io.manifest("altimeter-accuracy", config, {"wall_s": round(wall_s, 3)}, tables)
    with io.dir_lock(out):
        io.write_set(out, {**tables, layout.MANIFEST_FILE: io.json_text(manifest).encode()},
                     marker=layout.MANIFEST_FILE)
    return out
