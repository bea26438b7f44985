"""`gnc-meta report`: every evaluated experiment's tables, ours beside the paper's, as static
HTML (results/report/index.html) and its Markdown twin (index.md).

Per experiment: the paper's two tables with our cells marked where they are worse than the
paper's (every statistic is lower-is-better), the share of test episodes within the
landing limits, each paper cell over the training seeds (systematic gaps listed on top), each row's training time and machine from
its train_manifest.json, links to every manifest, and the figures `gnc-meta plot` wrote
(learning curves, sampled trajectories). The HTML is well-formed XML (every element
closed) so that a plain XML parser can check it; it needs no server and no script.
"""

from __future__ import annotations

import html
import os
from dataclasses import dataclass
from pathlib import Path

from gnc_meta.common import io, layout
from gnc_meta.experiments import ExperimentSpec
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.reporting import tables

FIGURES = (layout.CURVE_PLOT_FILE, layout.TRAJECTORY_PLOT_FILE)
STYLE = """body { font-family: sans-serif; max-width: 70em; margin: 2em auto; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
td.paper { color: #36c; }
td.worse { background: #fdd; }
img { max-width: 48%; margin: 0.2em; border: 1px solid #ddd; }
.dim { color: #777; font-size: 90%; }"""


@dataclass
class Section:
    """One experiment's part of the report, as (HTML, Markdown)."""

    html: list[str]
    markdown: list[str]


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _worse(ours, paper) -> bool:
    """Ours is worse where it is above the paper's value at the paper's printed precision
    (every statistic: lower is better)."""
    if ours is None or paper is None or ours != ours or paper != paper:
        return False
    return not tables.at_or_below_paper(ours, paper)


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path, start)).as_posix()


def _training(results_dir: Path, experiment: str, policy: str) -> dict | None:
    path = layout.row_dir(results_dir, experiment, policy) / layout.TRAIN_MANIFEST_FILE
    if not path.exists():
        return None
    manifest = io.read_json(path, "delete it and train again")
    wall = (manifest.get("timing") or {}).get("wall_s", manifest.get("wall_s"))  # older manifests: top level
    env = manifest.get("environment") or {}
    return {"wall_min": wall / 60 if isinstance(wall, (int, float)) else None,
            "episodes": manifest.get("episodes"), "threads": manifest.get("threads"),
            "machine": f"{env.get('cpus', '?')} CPUs, {env.get('platform', '?')}",
            "commit": ((manifest.get("code") or {}).get("commit") or "")[:10]}


def section(spec: ExperimentSpec, results_dir: Path, out_dir: Path) -> Section:
    built = tables.build(spec, results_dir)
    h = [f'<h2 id="{_e(spec.name)}">{_e(spec.name)}</h2>', f"<p>{_e(spec.description)}. "
         f"Reproduces {_e(spec.reproduces or 'no paper table')}.</p>"]
    m = [f"## {spec.name}", "", f"{spec.description}. Reproduces {spec.reproduces or 'no paper table'}.", ""]
    for t in built:
        h += [f"<h3>{_e(t.caption)}</h3>", "<table>",
              "<tr><th>policy</th><th>μ</th><th>σ</th><th>max</th><th>paper μ</th><th>paper σ</th>"
              "<th>paper max</th><th>episodes</th></tr>"]
        m += [f"### {t.caption}", "", "| policy | μ | σ | max | paper μ | paper σ | paper max | episodes |",
              "|---|---|---|---|---|---|---|---|"]
        for _, row in t.frame.iterrows():
            ours = [(row[f"ours_{s}"], row[f"paper_{s}"]) for s in tables.STATS]
            episodes = "--" if row["episodes"] is None or row["episodes"] != row["episodes"] else f"{int(row['episodes']):,}"
            cells = "".join(f'<td class="worse">{tables.fmt(o, t.decimals)}</td>' if _worse(o, p)
                            else f"<td>{tables.fmt(o, t.decimals)}</td>" for o, p in ours)
            cells += "".join(f'<td class="paper">{tables.fmt(p, t.decimals)}</td>' for _, p in ours)
            h.append(f"<tr><td>{_e(row['label'])}</td>{cells}<td>{episodes}</td></tr>")
            md = [f"**{tables.fmt(o, t.decimals)}**" if _worse(o, p) else tables.fmt(o, t.decimals) for o, p in ours]
            m.append(f"| {row['label']} | " + " | ".join(md + [tables.fmt(p, t.decimals) for _, p in ours])
                     + f" | {episodes} |")
        h.append("</table>")
        m.append("")
    h.append(f'<p class="dim">Ours are marked where worse than the paper\'s. Within the landing limits: '
             f"{_e(tables.within_limits(built[0]))}</p>")
    h.append(f'<p class="dim">Landed (touchdown): {_e(tables.landed_shares(built[0]))}</p>')
    m += ["Bold: worse than the paper's. Within the landing limits: " + tables.within_limits(built[0]), "",
          "Landed (touchdown): " + tables.landed_shares(built[0]), ""]
    navigation = tables.navigation_errors(built[0])
    if navigation:  # the rows that fly on their own estimate (drdv-pf): how wrong it was
        words = "Navigation error of the filter rows (|r_hat - r| at the end / RMS over the descent, then |v_hat - v|): "
        h.append(f'<p class="dim">{_e(words + navigation)}</p>')
        m += [words + navigation, ""]
    for note in tables.not_landed_notes(built[0]) + tables.gru_init_notes(built[0], spec, results_dir):
        h.append(f'<p class="dim">{_e(note)}</p>')
        m += [f"Note: {note}", ""]

    spread = tables.seed_spread(spec, results_dir)
    if not spread.empty:
        h += ["<h3>The paper's cells over training seeds</h3>",
              '<p class="dim">seed 0 is the table\'s row; reached: ours at or below the paper\'s for all seeds, '
              "some, or none (systematic)</p>", "<table>",
              "<tr><th>policy</th><th>cell</th><th>seeds</th><th>seed 0</th><th>min / median / max</th>"
              "<th>paper</th><th>reached</th></tr>"]
        m += ["### The paper's cells over training seeds", "",
              "Seed 0 is the table's row; reached: ours at or below the paper's for all seeds, some, or none "
              "(systematic).", "",
              "| policy | cell | seeds | seed 0 | min / median / max | paper | reached |", "|---|---|---|---|---|---|---|"]
        for _, row in spread.iterrows():
            cells = [f"{row['cell']} ({row['unit']})", row["seeds"], tables.fmt_cell(row, row["seed0"]),
                     " / ".join(tables.fmt_cell(row, row[k]) for k in ("min", "median", "max")),
                     tables.fmt_cell(row, row["paper"]), row["reached"]]
            worse = row["reached"] == tables.REACHED[2]
            h.append(f"<tr><td>{_e(row['label'])}</td>" + "".join(f"<td>{_e(c)}</td>" for c in cells[:-1])
                     + (f'<td class="worse">{_e(cells[-1])}</td>' if worse else f"<td>{_e(cells[-1])}</td>") + "</tr>")
            md = [c.replace("|", "\\|") for c in cells]
            m.append(f"| {row['label']} | " + " | ".join(md[:-1] + [f"**{md[-1]}**" if worse else md[-1]]) + " |")
        h.append("</table>")
        m.append("")

    h += ["<h3>Rows: training and files</h3>", "<table>",
          "<tr><th>policy</th><th>training</th><th>machine</th><th>commit</th><th>manifests</th></tr>"]
    m += ["### Rows: training and files", "", "| policy | training | machine | commit | manifests |", "|---|---|---|---|---|"]
    figures_h, figures_m = [], []
    for name in tables.evaluated_policies(results_dir, spec.name):
        row_dir = layout.row_dir(results_dir, spec.name, name)
        label = parse_policy(name).label
        trained = _training(results_dir, spec.name, name)
        when = "--" if not trained or trained["wall_min"] is None else (
            f"{trained['wall_min']:.1f} min, {trained['episodes']:,} episodes, {trained['threads']} thread(s)")
        links = [(f, _rel(row_dir / f, out_dir)) for f in (layout.MANIFEST_FILE, layout.TRAIN_MANIFEST_FILE)
                 if (row_dir / f).exists()]
        h.append(f"<tr><td>{_e(label)}</td><td>{_e(when)}</td><td>{_e(trained['machine'] if trained else '--')}</td>"
                 f"<td>{_e(trained['commit'] if trained else '--')}</td><td>"
                 + " ".join(f'<a href="{_e(href)}">{_e(f)}</a>' for f, href in links) + "</td></tr>")
        m.append(f"| {label} | {when} | {trained['machine'] if trained else '--'} | "
                 f"{trained['commit'] if trained else '--'} | " + " ".join(f"[{f}]({href})" for f, href in links) + " |")
        for figure in FIGURES:
            if (row_dir / figure).exists():
                href = _rel(row_dir / figure, out_dir)
                figures_h.append(f'<a href="{_e(href)}"><img src="{_e(href)}" alt="{_e(f"{label}: {figure}")}"/></a>')
                figures_m.append(f"![{label}: {figure}]({href})")
    h.append("</table>")
    m.append("")
    if figures_h:
        h += ["<h3>Figures</h3>", '<p class="dim">learning curves and sampled test trajectories '
              "(written by gnc-meta plot)</p>", "<p>", *figures_h, "</p>"]
        m += ["### Figures", "", *figures_m, ""]
    return Section(h, m)


def write(specs: list[ExperimentSpec], results_dir: Path) -> Path:
    """Write results/report/index.html and index.md (with a manifest) as one set; the
    experiments with nothing evaluated are left out (an error if that is all of them)."""
    out_dir = layout.report_dir(results_dir)
    sections, names, systematic = [], [], []
    for spec in specs:
        if tables.evaluated_policies(results_dir, spec.name):
            sections.append(section(spec, results_dir, out_dir))
            names.append(spec.name)
            systematic += [f"{spec.name}: {cell}" for cell in tables.systematic_cells(tables.seed_spread(spec, results_dir))]
    if not sections:
        which = f"for {', '.join(s.name for s in specs)} " if len(specs) < 4 else ""
        raise tables.NothingEvaluated(f"nothing evaluated {which}in {results_dir}; run: gnc-meta evaluate "
                                      + " ".join(s.name for s in specs if which) + layout.dir_option(results_dir))
    title = "gnc-meta: the paper's tables, ours beside the paper's"
    contents = "".join(f'<li><a href="#{_e(n)}">{_e(n)}</a></li>' for n in names)
    page = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8"/>', f"<title>{_e(title)}</title>",
            f"<style>{STYLE}</style>", "</head>", "<body>", f"<h1>{_e(title)}</h1>",
            '<p class="dim">Gaudet, Linares &amp; Furfaro, <i>Adaptive Guidance and Integrated Navigation with '
            "Reinforcement Meta-Learning</i>. 10,000 test episodes per row unless stated.</p>",
            f"<ul>{contents}</ul>", f"<h2>Systematic gaps ({len(systematic)} cells)</h2>",
            '<p class="dim">cells of the paper\'s tables that no evaluated training seed reaches</p>',
            "<ul>" + "".join(f"<li>{_e(c)}</li>" for c in systematic) + "</ul>"]
    for s in sections:
        page += s.html
    page += ["</body>", "</html>", ""]
    markdown = ([f"# {title}", "", f"## Systematic gaps ({len(systematic)} cells)", "",
                 "Cells of the paper's tables that no evaluated training seed reaches:", ""]
                + [f"- {c}" for c in systematic] + [""] + [line for s in sections for line in s.markdown])
    files = {layout.REPORT_HTML_FILE: "\n".join(page).encode(), layout.REPORT_MARKDOWN_FILE: "\n".join(markdown).encode()}
    manifest = io.manifest("report", {"experiments": names}, {}, files)
    io.ensure_dir(out_dir)
    with io.dir_lock(out_dir):
        io.write_set(out_dir, {**files, layout.MANIFEST_FILE: io.json_text(manifest).encode()},
                     marker=layout.REPORT_HTML_FILE)
    return out_dir / layout.REPORT_HTML_FILE
