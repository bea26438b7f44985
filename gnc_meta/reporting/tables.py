"""The paper's tables (terminal position and velocity norms) with our numbers beside the paper's."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from gnc_meta.common import io, layout
from gnc_meta.common.errors import UserError
from gnc_meta.experiments import ExperimentSpec
from gnc_meta.guidance.catalog import parse_policy, policy_names, sort_key

STATS = ("mean", "sigma", "max")
VELOCITY_SCALE = {"m/s": 1.0, "cm/s": 100.0}
HEIGHT_STATS = ("mean", "sigma", "min", "max")  # of the touchdown height above a shape model
# A navigating row's mean estimate errors (summary.json "navigation", gnc_meta.evaluation).
NAVIGATION = {"r_f": "nav_position_error_f_m", "r_rms": "nav_position_error_rms_m",
              "v_f": "nav_velocity_error_f_mps", "v_rms": "nav_velocity_error_rms_mps"}


SUMMARY_STATS = ("position_m", "velocity_mps")  # what the tables read: mean / sigma / max of each


def load_summary(out_dir: Path, experiment: str | None = None, policy: str | None = None,
                 seed: int = 0, results_dir: Path | None = None) -> dict | None:
    """The saved summary of an evaluation (gnc_meta.evaluation.save; None if there is none).
    A corrupt or incomplete file, numbers out of their range, or (given the row it is read
    for) a summary that its manifest does not vouch for, as that row's, by sha256, is a
    BadResultFile naming it: a table never prints a summary copied from another row or edited.
    `results_dir`: where the row lives, for the fix the message suggests."""
    path = out_dir / layout.SUMMARY_FILE
    if not path.exists():
        return None
    row = (f" -p {policy}" if policy else "") + (f" --train-seed {seed}" if seed else "")
    where = layout.dir_option(results_dir) if results_dir is not None else ""
    fix = f"delete it and evaluate again (gnc-meta evaluate{' ' + experiment if experiment else ''}{row}{where})"
    data = path.read_bytes()
    summary = io.read_json(path, fix)
    number = (int, float)
    ok = isinstance(summary, dict) and isinstance(summary.get("episodes"), int) and all(
        isinstance(summary.get(key), dict)
        and all(isinstance(summary[key].get(s), number) for s in ("mean", "sigma", "max"))
        for key in SUMMARY_STATS)
    if not ok:
        raise io.BadResultFile(f"{path} is not an evaluation summary (a number is missing); {fix}")
    stats = [summary[key][s] for key in SUMMARY_STATS for s in ("mean", "sigma", "max")]
    share = summary.get("success_rate", 0.0)
    if summary["episodes"] <= 0 or not all(math.isfinite(v) and v >= 0 for v in stats) \
            or not (isinstance(share, number) and 0.0 <= share <= 1.0):
        raise io.BadResultFile(f"{path} holds impossible numbers (episodes {summary['episodes']}, a negative or "
                               f"non-finite statistic, or a share outside 0 to 100 %); {fix}")
    if experiment is None:
        return summary
    manifest_path = out_dir / layout.MANIFEST_FILE
    if not manifest_path.exists():
        raise io.BadResultFile(f"{path} has no {layout.MANIFEST_FILE} beside it to say what it is; {fix}")
    manifest = io.read_json(manifest_path, fix)
    said = (manifest.get("experiment"), manifest.get("policy"), manifest.get("train_seed", 0))
    if said != (experiment, policy, seed):
        raise io.BadResultFile(f"{path} is not the summary of {experiment} {policy} training seed {seed}: its manifest "
                               f"says {said[0]} {said[1]} seed {said[2]}; {fix}")
    recorded = (manifest.get("files") or {}).get(layout.SUMMARY_FILE)
    if recorded is not None and recorded != io.sha256(data):  # manifests before 2026-12-14 recorded none
        raise io.BadResultFile(f"{path} is not the file its manifest recorded (sha256 differs): edited or "
                               f"copied; {fix}")
    return summary


class NothingEvaluated(UserError, LookupError):
    pass


@dataclass
class Table:
    quantity: str  # "position" | "velocity"
    caption: str
    unit: str
    decimals: int
    frame: pd.DataFrame  # rows: policies; columns: label, ours_*, paper_*, episodes
    mode: str = "deterministic"  # the test mode of our numbers (TEST_MODES)


TEST_MODES = ("deterministic", "noise")
"""The paper's test acts with the policy's mean ("deterministic", REFERENCE); "noise" with its
trained exploration noise (`gnc-meta evaluate --test-noise`, layout.test_dir)."""
MODE_NOTE = {"deterministic": "", "noise": " (tested with the policy's exploration noise)"}


def evaluated_policies(results_dir: Path, experiment: str, noise: bool = False) -> list[str]:
    """Names of the policies with a saved evaluation of `experiment` (with `noise`: with a saved
    test with exploration noise)."""
    filename = f"{layout.TEST_NOISE_DIR}/{layout.SUMMARY_FILE}" if noise else layout.SUMMARY_FILE
    return policy_names(layout.rows_with(results_dir, experiment, filename))


def test_modes(spec: ExperimentSpec, results_dir: Path) -> tuple[str, ...]:
    """The test modes the tables show: the deterministic test, and the test with exploration noise
    where the experiment reports it (ExperimentSpec.test_modes) or one has been evaluated."""
    noise = "noise" in spec.test_modes or bool(evaluated_policies(results_dir, spec.name, noise=True))
    return TEST_MODES if noise else TEST_MODES[:1]


def table_sources(results_dir: Path, experiment: str) -> dict[str, Path]:
    """The summaries the tables are built from: the row's name for the deterministic test,
    NAME/test-noise for the test with noise (the table manifest's keys)."""
    sources = {name: layout.row_dir(results_dir, experiment, name) / layout.SUMMARY_FILE
               for name in evaluated_policies(results_dir, experiment)}
    for name in evaluated_policies(results_dir, experiment, noise=True):
        sources[f"{name}/{layout.TEST_NOISE_DIR}"] = (layout.test_dir(results_dir, experiment, name, noise=True)
                                                      / layout.SUMMARY_FILE)
    return sources


def build(spec: ExperimentSpec, results_dir: Path) -> list[Table]:
    """The position and velocity tables of each test mode (test_modes), deterministic first."""
    if not evaluated_policies(results_dir, spec.name) and not evaluated_policies(results_dir, spec.name, True):
        raise NothingEvaluated(
            f"nothing evaluated for {spec.name} in {results_dir}; run: gnc-meta evaluate {spec.name}"
            + layout.dir_option(results_dir))
    return [t for mode in test_modes(spec, results_dir) for t in _build_mode(spec, results_dir, mode)]


def _build_mode(spec: ExperimentSpec, results_dir: Path, mode: str) -> list[Table]:
    noise = mode == "noise"
    ours = evaluated_policies(results_dir, spec.name, noise)
    paper = spec.paper
    paper_rows = [n for n in (paper.position_m if paper else ()) if parse_policy(n).learned or not noise]
    names = sorted(set(ours) | set(paper_rows), key=sort_key)
    if not names:  # no paper row and nothing tested in this mode
        return []
    unit = spec.velocity_unit
    tables = []
    for quantity, key, scale, caption_default in (
            ("position", "position_m", 1.0, f"{spec.name}: Norm of Terminal Position (m)"),
            ("velocity", "velocity_mps", VELOCITY_SCALE[unit], f"{spec.name}: Norm of Terminal Velocity ({unit})")):
        rows = []
        for name in names:
            summary = load_summary(layout.test_dir(results_dir, spec.name, name, noise=noise), spec.name, name,
                                   results_dir=results_dir)
            label = (paper.labels.get(name) if paper else None) or parse_policy(name).label
            row = {"policy": name, "label": label,
                   "episodes": summary["episodes"] if summary else None}
            outcomes = (summary or {}).get("outcomes", {})
            row["within_limits"] = (summary or {}).get("success_rate")
            row["landed"] = outcomes["landed"] / summary["episodes"] if "landed" in outcomes else None
            row["timeouts"], row["diverged"] = outcomes.get("timeout"), outcomes.get("diverged")
            if spec.sim.glideslope_constraint is not None:  # exp3: episodes the constraint ended
                row["glideslope_ended"] = outcomes.get("glideslope")
            for s in STATS:
                row[f"ours_{s}"] = summary[key][s] * scale if summary else None
            height = (summary or {}).get(layout.TOUCHDOWN_HEIGHT)  # exp6: above the shape model
            if quantity == "position" and height:
                row.update({f"height_{s}": height[s] for s in HEIGHT_STATS})
            navigation = (summary or {}).get("navigation")  # drdv-pf: its own estimate's error
            if quantity == "position" and navigation:
                row.update({f"nav_{key}": navigation[column]["mean"] for key, column in NAVIGATION.items()})
            ref = None
            if paper:
                ref = (paper.position_m if quantity == "position" else paper.velocity).get(name)
            for s in STATS:
                row[f"paper_{s}"] = getattr(ref, s) if ref else None
            rows.append(row)
        caption = caption_default
        if paper:
            caption = paper.position_caption if quantity == "position" else paper.velocity_caption
        decimals = 1 if quantity == "position" or unit == "cm/s" else 2
        tables.append(Table(quantity, caption + MODE_NOTE[mode], "m" if quantity == "position" else unit, decimals,
                            pd.DataFrame(rows).set_index("policy"), mode))
    return tables


SPREAD_STATS = ("mean", "max")  # the statistics whose spread across training seeds is shown


def printed_decimals(value: float) -> int:
    """Decimals of a paper number as we store it (at least 1: 1.00 is stored as 1.0)."""
    text = repr(float(value))
    return max(len(text.split(".")[1]), 1) if "." in text and "e" not in text else 1


def at_or_below_paper(ours: float, paper: float) -> bool:
    """A cell matches the paper when ours, rounded to the paper's printed decimals, is no larger
    (../shared/tools/paper_gap.py's rule)."""
    return round(ours, printed_decimals(paper)) <= paper


def paper_cells(spec: ExperimentSpec, name: str, summary: dict) -> tuple[int, int]:
    """(cells at or below the paper, cells the paper prints) of one evaluation of row `name`:
    the mean and max of |r_f| and |v_f| (SPREAD_STATS), in the paper's units."""
    paper = spec.paper
    if paper is None:
        return 0, 0
    hits = total = 0
    for refs, key, scale in ((paper.position_m, "position_m", 1.0),
                             (paper.velocity, "velocity_mps", VELOCITY_SCALE[paper.velocity_unit])):
        ref = refs.get(name)
        for stat in SPREAD_STATS if ref else ():
            total += 1
            hits += at_or_below_paper(summary[key][stat] * scale, getattr(ref, stat))
    return hits, total


SPREAD_CELLS = (("position", "position_m", "|r_f|"), ("velocity", "velocity_mps", "|v_f|"))
REACHED = ("all", "some", "systematic")
"""Whether the paper's value of a cell is reached (ours at or below it) by every evaluated
training seed, by some, or by none: a "systematic" gap belongs to our training, not to the
seed drawn (../shared/tools/seed_gap.py's rule)."""


def seed_spread(spec: ExperimentSpec, results_dir: Path) -> pd.DataFrame:
    """One row per cell of the paper's tables (mean and max of |r_f| and |v_f|, SPREAD_STATS)
    of every learned policy with an evaluated training seed, in the table's units: the seeds,
    seed 0's value, the min / median / max over seeds, the paper's value and `reached`
    (REACHED; "--" where the paper has no value). The table's own row stays seed 0."""
    unit = spec.velocity_unit
    rows = []
    for name in evaluated_policies(results_dir, spec.name):
        pid = parse_policy(name)
        seeds = layout.seeds_with(results_dir, spec.name, name, layout.SUMMARY_FILE)
        if not pid.learned or not seeds:
            continue
        summaries = [load_summary(layout.seed_dir(results_dir, spec.name, name, s), spec.name, name, s,
                                  results_dir=results_dir) for s in seeds]
        label = (spec.paper.labels.get(name) if spec.paper else None) or pid.label
        for quantity, key, symbol in SPREAD_CELLS:
            scale = 1.0 if quantity == "position" else VELOCITY_SCALE[unit]
            refs = (spec.paper.position_m if quantity == "position" else spec.paper.velocity) if spec.paper else {}
            ref = refs.get(name)
            for stat in SPREAD_STATS:
                values = pd.Series([summary[key][stat] * scale for summary in summaries])
                paper = getattr(ref, stat) if ref else None
                if paper is None:
                    reached = "--"
                else:
                    hits = sum(at_or_below_paper(v, paper) for v in values)
                    reached = REACHED[0] if hits == len(values) else REACHED[1] if hits else REACHED[2]
                rows.append({"policy": name, "label": label, "cell": f"{symbol} {stat}", "quantity": quantity,
                             "stat": stat, "unit": "m" if quantity == "position" else unit,
                             "seeds": ",".join(map(str, seeds)),
                             "seed0": values.iloc[0] if seeds[0] == 0 else float("nan"),
                             "min": values.min(), "median": values.median(), "max": values.max(),
                             "paper": paper, "reached": reached})
    return pd.DataFrame(rows).set_index("policy") if rows else pd.DataFrame()


def systematic_cells(spread: pd.DataFrame) -> list[str]:
    """'Meta-RL 20 steps |v_f| mean (1.45 to 1.62 m/s, paper 1.17; seeds 0,1,2)' for each
    systematic cell of a seed_spread."""
    if spread.empty:
        return []
    rows = spread[spread["reached"] == REACHED[2]]
    out = []
    for _, row in rows.iterrows():
        low, high = fmt_cell(row, row["min"]), fmt_cell(row, row["max"])
        values = low if low == high else f"{low} to {high}"
        seeds = row["seeds"].split(",")
        out.append(f"{row['label']} {row['cell']} ({values} {row['unit']}, paper {fmt_cell(row, row['paper'])}; "
                   f"seed{'s' if len(seeds) > 1 else ''} {row['seeds']})")
    return out


def fmt_cell(row, value) -> str:
    """A seed_spread value at the table's decimals (1 for m and cm/s, 2 for m/s)."""
    return fmt(value, 2 if row["unit"] == "m/s" else 1)


def write_seed_spread(spec: ExperimentSpec, spread: pd.DataFrame, results_dir: Path) -> Path:
    path = layout.table_path(results_dir, spec.name, layout.SEED_TABLE_FILE)
    io.atomic_write(path, lambda p: spread.reset_index().to_csv(p, index=False, float_format="%.6g"))
    return path


def within_limits(table: Table) -> str:
    """'DR/DV 9.0 %, RL 53.9 %, ...': the share of test episodes that earned the landing bonus."""
    evaluated = table.frame[table.frame["episodes"].notna()]
    return ", ".join(f"{row['label']} {fmt_percent(row['within_limits'])}" for _, row in evaluated.iterrows())


def landed_shares(table: Table) -> str:
    """'RL 99.1 %, ...': the share of test episodes that ended on the ground (touchdown), within
    the landing limits or not."""
    evaluated = table.frame[table.frame["episodes"].notna()]
    return ", ".join(f"{row['label']} {fmt_percent(row['landed'])}" for _, row in evaluated.iterrows())


def touchdown_heights(table: Table) -> str | None:
    """'RL 0.4 / 0.3 / -1.2 / 2.0, ...' (m): mean / sigma / min / max of the terminal height
    above the shape model, for the rows that report it (exp6); None if none does."""
    if "height_mean" not in table.frame:
        return None
    rows = table.frame[table.frame["height_mean"].notna()]
    return ", ".join(f"{row['label']} " + " / ".join(fmt(row[f"height_{s}"], 1) for s in HEIGHT_STATS)
                     for _, row in rows.iterrows())


def navigation_errors(table: Table) -> str | None:
    """'DR/DV + filter 9.4 / 27.4 m, 0.20 / 0.23 m/s': mean navigation error at the end
    / RMS over the descent, of the rows with their own navigation (drdv-pf); None if none has."""
    if "nav_r_f" not in table.frame:
        return None
    rows = table.frame[table.frame["nav_r_f"].notna()]
    return ", ".join(f"{row['label']} {fmt(row['nav_r_f'], 1)} / {fmt(row['nav_r_rms'], 1)} m, "
                     f"{fmt(row['nav_v_f'], 3)} / {fmt(row['nav_v_rms'], 3)} m/s" for _, row in rows.iterrows())


def not_landed_notes(table: Table) -> list[str]:
    """One line per policy whose test episodes did not all end on the ground: the share that
    landed and how the others ended. Their |r_f| and |v_f| are the state when the episode
    stopped, so a hovering policy can look precise."""
    notes = []
    for _, row in table.frame.iterrows():
        counts = {k: 0 if pd.isna(row.get(k)) else int(row[k]) for k in ("glideslope_ended", "timeouts", "diverged")}
        parts = [f"{counts[key]:,} {words}" for key, words in (
            ("glideslope_ended", "ended by the glideslope constraint"), ("timeouts", "at the time limit"),
            ("diverged", "diverged")) if counts[key]]
        if parts:
            landed = "" if pd.isna(row["landed"]) else f"{fmt_percent(row['landed'])} landed; "
            notes.append(f"{row['label']}: {landed}{', '.join(parts)} (of {int(row['episodes']):,} test "
                         "episodes); their terminal state is where they stopped, not a touchdown.")
    return notes


def gru_init_notes(table: Table, spec: ExperimentSpec, results_dir: Path) -> list[str]:
    """One line per GRU row trained with a GRU weight init other than the default (the
    authors' stacked draw, docs/fidelity.md): it is not what `reproduce` would train now."""
    from gnc_meta.guidance import GRU_INIT as default
    from gnc_meta.learning import LEGACY_TRAIN

    notes = []
    for policy, row in table.frame.iterrows():
        manifest = layout.seed_dir(results_dir, spec.name, policy, 0) / layout.TRAIN_MANIFEST_FILE
        if not manifest.exists():
            continue
        train = io.read_json(manifest, fix="delete it and retrain the row (gnc-meta train --restart)").get("train", {})
        init = train.get("gru_init", LEGACY_TRAIN["gru_init"])
        if train.get("recurrent") and init != default:
            notes.append(f"{row['label']}: trained with the {init!r} GRU weight init, not the default "
                         f"{default!r}; gnc-meta reproduce retrains it.")
    return notes


def fmt(value, decimals: int) -> str:
    return "--" if value is None or pd.isna(value) else f"{value:.{decimals}f}"


def fmt_percent(fraction) -> str:
    return "--" if fraction is None or pd.isna(fraction) else f"{100 * fraction:.1f} %"


def to_latex(spec: ExperimentSpec, tables: list[Table]) -> str:
    """booktabs tables laid out like the paper's, with the paper's values beside ours."""
    out = [f"% gnc-meta: {spec.name}; written by `gnc-meta table {spec.name} --latex`",
           "% requires \\usepackage{booktabs}"]
    for t in tables:
        suffix = "" if t.mode == TEST_MODES[0] else f"-{t.mode}"
        out += ["\\begin{table}[h]", "\\centering", f"\\caption{{{t.caption}}}",
                f"\\label{{tab:gnc-meta-{spec.name}-{t.quantity}{suffix}}}",
                "\\begin{tabular}{l rrr rrr}", "\\toprule",
                " & \\multicolumn{3}{c}{gnc-meta} & \\multicolumn{3}{c}{paper} \\\\",
                "\\cmidrule(lr){2-4} \\cmidrule(lr){5-7}",
                "Statistic & $\\mu$ & $\\sigma$ & max & $\\mu$ & $\\sigma$ & max \\\\", "\\midrule"]
        for _, row in t.frame.iterrows():
            cells = [fmt(row[f"ours_{s}"], t.decimals) for s in STATS]
            cells += [fmt(row[f"paper_{s}"], t.decimals) for s in STATS]
            out.append(f"{row['label']} & " + " & ".join(cells) + " \\\\")
        out += ["\\bottomrule", "\\end{tabular}"]
        out += [f"\\par\\footnotesize {note}" for note in not_landed_notes(t)]
        out += ["\\end{table}", ""]
    return "\n".join(out)


def to_csv_frame(tables: list[Table]) -> pd.DataFrame:
    """One row per (quantity, policy); with more than one test mode, a leading `test` column."""
    modes = len({t.mode for t in tables}) > 1
    parts = []
    for t in tables:
        frame = t.frame.reset_index()
        frame.insert(0, "unit", t.unit)
        frame.insert(0, "quantity", t.quantity)
        if modes:
            frame.insert(0, "test", t.mode)
        parts.append(frame)
    return pd.concat(parts, ignore_index=True)


def to_csv_text(tables: list[Table]) -> str:
    return to_csv_frame(tables).to_csv(index=False, float_format="%.6g")
