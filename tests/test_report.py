"""gnc-meta report: well-formed static HTML and its Markdown twin, from real evaluations."""

from __future__ import annotations

import json
import shutil
import subprocess
import xml.etree.ElementTree as ET

import pytest
from cli_helpers import assert_ok, assert_user_error, invoke

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.guidance.catalog import parse_policy

# An experiment whose paper table has a DR/DV row, so that ours can be marked against it.
SPEC = next(s for s in experiments.REGISTRY.values()
            if s.drdv is not None and s.paper is not None and "drdv" in s.paper.position_m)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    results = tmp_path_factory.mktemp("results")
    assert_ok(invoke("evaluate", SPEC.name, "-p", "drdv", "-n", 40, "--threads", 1, "--results-dir", results))
    assert_ok(invoke("report", "--results-dir", results))
    return results


def parse(path):
    return ET.fromstring(path.read_text().replace("<!DOCTYPE html>", "", 1))


def test_report_is_well_formed_and_holds_the_tables(report):
    out = layout.report_dir(report)
    root = parse(out / layout.REPORT_HTML_FILE)
    assert root.tag == "html"
    headings = [h.text for h in root.iter("h2")]
    assert headings[0] == "Systematic gaps (0 cells)"  # DR/DV only: no learned cell
    assert headings[1:] == [SPEC.name]  # only what was evaluated
    captions = [h.text for h in root.iter("h3")]
    assert SPEC.paper.position_caption in captions and SPEC.paper.velocity_caption in captions
    summary = json.loads((layout.row_dir(report, SPEC.name, "drdv") / layout.SUMMARY_FILE).read_text())
    first_row = next(tr for tr in root.iter("tr") if tr.find("td") is not None)
    cells = [td.text for td in first_row.findall("td")]
    assert cells[0] == "DR/DV" and cells[1] == f"{summary['position_m']['mean']:.1f}"
    paper = SPEC.paper.position_m["drdv"]
    assert cells[4] == f"{paper.mean:.1f}" and cells[-1] == "40"
    marked = [td for td in first_row.findall("td") if td.get("class") == "worse"]
    worse = [s for s in ("mean", "sigma", "max") if round(summary["position_m"][s], 1) > getattr(paper, s)]
    assert len(marked) == len(worse)
    links = [a.get("href") for a in root.iter("a")]
    assert f"../{SPEC.name}/drdv/{layout.MANIFEST_FILE}" in links
    assert (out / layout.REPORT_MARKDOWN_FILE).read_text().startswith("# gnc-meta")
    manifest = json.loads((out / layout.MANIFEST_FILE).read_text())
    assert manifest["stage"] == "report" and manifest["experiments"] == [SPEC.name]


def test_report_of_nothing_is_refused(tmp_path):
    assert_user_error(invoke("report", "--results-dir", tmp_path), "nothing evaluated")
    assert not layout.report_dir(tmp_path).exists()


BROWSER = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


@pytest.mark.browser
@pytest.mark.skipif(BROWSER is None, reason="no headless Chromium (apt-get install chromium)")
def test_report_renders_in_a_headless_browser(report, tmp_path):
    shot = tmp_path / "report.png"
    page = (layout.report_dir(report) / layout.REPORT_HTML_FILE).resolve().as_uri()
    subprocess.run([BROWSER, "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
                    "--window-size=1200,900", page], check=True, capture_output=True, timeout=120)
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000  # a page was drawn, not a blank error


def test_tables_name_the_gru_rows_trained_with_the_stacked_init(tmp_path):
    """GRU rows trained with a GRU init other than the default (stacked) get a note; MLPs and
    GRUs trained stacked (recorded, or before the field existed) do not."""
    import pandas as pd

    from gnc_meta.reporting import tables

    spec = next(iter(experiments.REGISTRY.values()))
    trains = {"mlp": {"recurrent": False}, "gru20": {"recurrent": True},  # no gru_init: stacked
              "gru60": {"recurrent": True, "gru_init": "per_gate"}}
    for policy, train in trains.items():
        row = layout.seed_dir(tmp_path, spec.name, policy, 0)
        row.mkdir(parents=True)
        (row / layout.TRAIN_MANIFEST_FILE).write_text(json.dumps({"train": train}))
    frame = pd.DataFrame({"label": ["RL", "Meta-RL 20", "Meta-RL 60", "DR/DV"]},
                         index=pd.Index(["mlp", "gru20", "gru60", "drdv"], name="policy"))
    notes = tables.gru_init_notes(tables.Table("position", "", "m", 1, frame), spec, tmp_path)
    assert len(notes) == 1 and notes[0].startswith("Meta-RL 60:") and "'per_gate'" in notes[0]


def test_seed_spread_says_which_seeds_reach_each_paper_cell(tmp_path):
    """Per cell: seed 0, min / median / max over seeds, and all / some / systematic against the
    paper's value; `gnc-meta report` lists the systematic cells."""
    from gnc_meta.reporting import tables

    spec = next(s for s in experiments.REGISTRY.values() if s.paper is not None
                and any(parse_policy(p).learned for p in s.paper.position_m))
    policy = next(p for p in spec.paper.position_m if parse_policy(p).learned)
    ref_r, ref_v = spec.paper.position_m[policy], spec.paper.velocity[policy]
    scale = tables.VELOCITY_SCALE[spec.paper.velocity_unit]
    # |r_f| mean: every seed at the paper's value; max: only seed 1 below; |v_f|: every seed above
    by_seed = {0: (ref_r.mean, ref_r.max * 2, ref_v.mean / scale * 2), 1: (ref_r.mean / 2, ref_r.max / 2, ref_v.mean / scale * 3),
               2: (ref_r.mean, ref_r.max * 3, ref_v.mean / scale * 4)}
    for seed, (r_mean, r_max, v_mean) in by_seed.items():
        row = layout.seed_dir(tmp_path, spec.name, policy, seed)
        row.mkdir(parents=True)
        stats = lambda mean, top: {"mean": mean, "sigma": 0.0, "max": top, "min": 0.0}  # noqa: E731
        summary = {"episodes": 10, **{key: stats(1.0, 1.0) for key in tables.SUMMARY_STATS},
                   "position_m": stats(r_mean, r_max), "velocity_mps": stats(v_mean, v_mean * 10)}
        (row / layout.SUMMARY_FILE).write_text(json.dumps(summary))
        (row / layout.MANIFEST_FILE).write_text(json.dumps({"experiment": spec.name, "policy": policy,
                                                            "train_seed": seed}))
    spread = tables.seed_spread(spec, tmp_path).set_index("cell")
    assert spread.loc["|r_f| mean", "reached"] == "all"
    assert spread.loc["|r_f| max", "reached"] == "some"
    assert spread.loc["|r_f| max", "seed0"] == pytest.approx(ref_r.max * 2)
    assert spread.loc["|r_f| max", "median"] == pytest.approx(ref_r.max * 2)
    assert spread.loc["|r_f| max", ["min", "max"]].tolist() == pytest.approx([ref_r.max / 2, ref_r.max * 3])
    assert spread.loc["|v_f| mean", "reached"] == "systematic"
    systematic = tables.systematic_cells(tables.seed_spread(spec, tmp_path))
    assert any("|v_f| mean" in line and "seeds 0,1,2" in line for line in systematic)
    assert not any("|r_f|" in line for line in systematic)


def test_report_gives_a_filter_rows_navigation_error(tmp_path):
    from gnc_meta.sim.sensors import AltimeterSpec  # the filter rows fly on altimeter or LIDAR beams

    sensor = next(s for s in experiments.REGISTRY.values() if isinstance(s.sim.observation, AltimeterSpec))
    assert_ok(invoke("evaluate", sensor.name, "-p", "drdv-pf8", "-n", 4, "--results-dir", tmp_path))
    assert_ok(invoke("report", "--results-dir", tmp_path))
    summary = json.loads((layout.row_dir(tmp_path, sensor.name, "drdv-pf8") / layout.SUMMARY_FILE).read_text())
    error = summary["navigation"]["nav_position_error_f_m"]["mean"]
    text = (layout.report_dir(tmp_path) / layout.REPORT_MARKDOWN_FILE).read_text()
    line = next(line for line in text.splitlines() if line.startswith("Navigation error"))
    assert f"DR/DV + filter (8) {error:.1f} /" in line
