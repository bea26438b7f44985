"""Experiment 3 (radar altimeters over a DTM): the specs' constants, the glideslope
constraint, a tiny training and its evaluation, the altimeter-accuracy table, and bad
terrain where the commands read it (one line, exit 2, nothing written)."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import replace

import pandas as pd
import pytest
import torch

from cli_helpers import assert_ok, assert_user_error, invoke, rewrite_summary
from gnc_meta import experiments
from gnc_meta.experiments import exp3
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.reward import Outcome, constraint_margin
from gnc_meta.sim.sensors import AltimeterSpec
from gnc_meta.sim.spec import CONE_READING, GlideslopeConstraint, upgrade_spec_json
from gnc_meta.sim.terrain import file_sha256
from test_terrain import small_terrain

F64 = torch.float64


def test_exp3_constants():
    spec = experiments.get("exp3")
    sim = spec.sim
    assert spec.train_episodes == 90_000 and spec.policies == ("mlp", "gru1", "gru20", "gru120", "gru200")
    assert spec.drdv is None  # the paper compares no DR/DV here
    assert sim.initial.velocity_mps.low == (-70.0, -30.0, -90.0) and sim.initial.velocity_mps.high == (-30.0, 30.0, -70.0)
    assert sim.initial.mass_kg.low == (1800.0,) and sim.initial.mass_kg.high == (2200.0,)  # +-10 %
    gc = sim.glideslope_constraint  # the authors' (REFERENCE, Exp3)
    assert gc == GlideslopeConstraint() and gc.measure == "path" and gc.stream == "shaping"
    assert (gc.min_ratio, gc.margin, gc.tau, gc.penalty, gc.ref_height_m) == (0.5, 0.1, 0.05, -50.0, 2.0)
    sensor = sim.observation
    assert sensor.dim == 8 and sensor.beams.off_boresight_deg == (22.5,) * 4
    assert sensor.beams.azimuth_deg == (0.0, 90.0, 180.0, 270.0)
    assert sensor.pointing.kind == "velocity" and sensor.pointing.offset == (-0.25, 0.0, -1.0)
    assert sensor.surface.target_m == (4000.0, 4000.0, 400.0) and sensor.surface.model == "fast"
    assert sensor.surface.plane_spacing_m == 1.0 and sensor.max_range_m == 10_000.0
    assert spec.paper.position_m["gru200"].mean == 59 and spec.paper.velocity["mlp"].max == 145


def test_pointing_constants():
    spec = experiments.get("exp3-pointing")
    sim = spec.sim
    assert spec.train_episodes == 60_000 and spec.policies == ("mlp", "gru1", "gru20", "gru60", "gru120")
    assert sim.observation.pointing.kind == "target" and sim.glideslope_constraint is None
    assert sim.observation.surface.target_m == (4000.0, 4000.0, 330.0)
    ic = sim.initial
    assert ic.position_m.low == (0.0, -500.0, 1000.0) and ic.position_m.high == (1000.0, 500.0, 1000.0)
    assert ic.velocity_mps.low == (-30.0, -30.0, -50.0) and ic.velocity_mps.high == (-10.0, 30.0, -40.0)
    assert spec.paper.velocity["gru20"].mean == 1.61
    assert experiments.get("exp3-exact").sim.observation.surface.model == "exact"


def test_pointing_beams_bracket_the_target():
    sim = LanderSim(experiments.get("exp3-pointing").sim, 16, torch.Generator().manual_seed(0))
    obs = sim.observe().vector  # ranges: the beams hit the ground around the target
    r = sim.rows.state.r
    assert bool((obs[:, :4] > 0.8 * r.norm(dim=-1, keepdim=True) - 400).all())
    assert bool((obs[:, :4] < 10_000).all())


def test_constraint_margin_values():
    spec = experiments.get("exp3").sim
    gs = torch.tensor([0.3, 0.5, 0.55, 0.6 - 1e-9, 0.6, 0.61, 100.0, math.inf], dtype=F64)
    got = constraint_margin(spec, gs)
    want = [-1.0, -1.0, -math.exp(-1.0), -math.exp(-2.0), 0.0, 0.0, 0.0, 0.0]  # -0.135 at the margin's edge
    assert got.tolist() == pytest.approx(want, abs=1e-7)
    assert constraint_margin(replace(spec, glideslope_constraint=CONE_READING), gs) == 0.0  # no dense term
    assert constraint_margin(replace(spec, glideslope_constraint=None), gs) == 0.0


def step_from(spec, r, v):
    """One step of rows started at r, v (lists of 3): (output, r before, r after)."""
    sim = LanderSim(spec, len(r), torch.Generator().manual_seed(1))
    st = sim.rows.state
    st.r, st.v = torch.tensor(r, dtype=F64), torch.tensor(v, dtype=F64)
    before = st.r.clone()
    out = sim.step(torch.tensor([[0.0, 0.0, 0.3]] * len(r), dtype=F64))
    return out, before, sim.rows.state.r


def test_path_glideslope_constraint_penalises_and_ends_in_the_shaping_stream():
    spec = experiments.get("exp3").sim
    # Descending 4 m a step (the reference: the position before it, more than 2 m above), sideways
    # 2, 7.4, 14 m: gs about 2, 0.55, 0.29; the last row descends 1 m only: no reference (gs 100).
    out, before, after = step_from(spec, [[1000.0, 0.0, 2000.0]] * 4,
                                   [[-10.0, 0.0, -20.0], [-37.0, 0.0, -20.0], [-70.0, 0.0, -20.0], [-70.0, 0.0, -5.0]])
    drop = (before[:, 2] - after[:, 2]).abs()
    gs = drop / (before[:, :2] - after[:, :2]).norm(dim=-1)
    assert drop[3] < 2.0 and 1.9 < gs[0] < 2.1 and 0.5 < gs[1] < 0.6 and gs[2] < 0.5
    dense = torch.where(gs < 0.6, -torch.exp(-(gs - 0.5).clamp_min(0) / 0.05), torch.zeros_like(gs))
    dense[3] = 0.0
    assert out.terms.constraint_margin.tolist() == pytest.approx(dense.tolist())
    assert out.terms.constraint.tolist() == [0.0, 0.0, -50.0, 0.0]
    assert out.outcome.tolist() == [int(Outcome.RUNNING), int(Outcome.RUNNING), int(Outcome.GLIDESLOPE),
                                    int(Outcome.RUNNING)]
    assert out.terminated.tolist() == [False, False, True, False]
    # Both terms in the shaping stream, none in the bonus stream.
    plain = out.terms.tracking + out.terms.effort + out.terms.bias
    assert (out.reward_shaping - plain).tolist() == pytest.approx((dense + out.terms.constraint).tolist())
    assert out.reward_terminal.tolist() == [0.0] * 4


def test_path_glideslope_constraint_ends_a_touchdown():
    # 3 m up, 20 m/s down and 70 m/s sideways: touches down in the step along a path below 0.5.
    spec = experiments.get("exp3").sim
    out, before, after = step_from(spec, [[10.0, 0.0, 3.0]], [[-70.0, 0.0, -20.0]])
    assert float(after[0, 2]) < 0 and float((before[0, 2] - after[0, 2]) / (before[0, :2] - after[0, :2]).norm()) < 0.5
    assert out.outcome.tolist() == [int(Outcome.GLIDESLOPE)] and out.terminated.tolist() == [True]
    assert out.end.landed.tolist() == [False] and out.success.tolist() == [False]
    assert out.reward_shaping[0] < -50.0 and out.reward_terminal.tolist() == [0.0]
    # The cone reading does not check a touchdown: the same step lands.
    cone = replace(spec, glideslope_constraint=CONE_READING)
    out, _, _ = step_from(cone, [[10.0, 0.0, 3.0]], [[-70.0, 0.0, -20.0]])
    assert out.outcome.tolist() == [int(Outcome.LANDED)] and out.terms.constraint.tolist() == [0.0]


def test_cone_reading_ends_outside_the_cone_in_the_terminal_stream():
    cone = replace(experiments.get("exp3").sim, glideslope_constraint=CONE_READING)
    out, _, after = step_from(cone, [[1000.0, 0.0, 2000.0], [2000.0, 0.0, 990.0], [1000.0, 1000.0, 2000.0]],
                              [[0.0, 0.0, -10.0]] * 3)
    # z / |r_xy| after the step: ~2.0 (inside), ~0.49 (outside the 0.5 cone), ~1.4 (inside)
    assert out.outcome.tolist() == [int(Outcome.RUNNING), int(Outcome.GLIDESLOPE), int(Outcome.RUNNING)]
    assert out.terms.constraint.tolist() == [0.0, -50.0, 0.0] and out.reward_terminal.tolist() == [0.0, -50.0, 0.0]
    assert out.terms.constraint_margin == 0.0
    # Without the constraint (exp1 ...) the same state runs on.
    plain = replace(cone, glideslope_constraint=None)
    assert not bool(step_from(plain, [[2000.0, 0.0, 990.0]], [[0.0, 0.0, -10.0]])[0].done.any())


def test_old_manifests_read_as_the_cone_reading():
    old = {"glideslope_constraint": {"min_ratio": 0.5, "penalty": -50.0}}
    assert upgrade_spec_json(old)["glideslope_constraint"] == dataclasses.asdict(CONE_READING)
    assert upgrade_spec_json({"glideslope_constraint": None})["glideslope_constraint"] is None


def test_no_glideslope_constraint_where_the_beams_point_at_the_target():
    pointing = [s for s in experiments.REGISTRY.values()
                if isinstance(s.sim.observation, AltimeterSpec) and s.sim.observation.pointing.kind == "target"]
    assert len(pointing) >= 3 and all(s.sim.glideslope_constraint is None for s in pointing)


def test_tiny_training_then_evaluation(tmp_path):
    assert_ok(invoke("train", "exp3", "--policy", "mlp", "--episodes", 30, "--results-dir", tmp_path))
    assert (tmp_path / "exp3" / "mlp" / "policy.pt").exists()
    assert_ok(invoke("evaluate", "exp3", "-p", "mlp", "-n", 200, "--results-dir", tmp_path))
    episodes = pd.read_csv(tmp_path / "exp3" / "mlp" / "episodes.csv.gz")
    assert len(episodes) == 200 and set(episodes["outcome"]) <= {"landed", "glideslope", "timeout", "diverged"}
    result = assert_ok(invoke("table", "exp3", "--csv", "--results-dir", tmp_path))
    assert "Experiment 3" in result.output and "131" in result.output  # the paper's RL mean beside ours
    # The table says how the episodes ended: the share that landed, then the others by cause.
    summary_path = tmp_path / "exp3" / "mlp" / "summary.json"
    summary = json.loads(summary_path.read_text())
    summary["outcomes"] = {"landed": 150, "timeout": 10, "diverged": 0, "glideslope": 40}
    rewrite_summary(summary_path, summary)
    text = " ".join(assert_ok(invoke("table", "exp3", "--results-dir", tmp_path)).output.split())  # unwrapped
    assert "RL: 75.0 % landed; 40 ended by the glideslope constraint, 10 at the time limit (of 200" in text
    assert "landed (touchdown, within the limits or not): RL 75.0 %" in text
    manifest = json.loads((tmp_path / "exp3" / "mlp" / "manifest.json").read_text())
    assert manifest["sim"]["observation"]["surface"]["sha256"] == exp3.TERRAIN_SHA256


def test_altimeter_accuracy_table(tmp_path):
    result = assert_ok(invoke("altimeter-accuracy", "--rays", 200, "--results-dir", tmp_path))
    out = tmp_path / "altimeter-accuracy"
    table = pd.read_csv(out / "table.csv")
    assert table["elevation_m"].tolist() == [500.0, 600.0, 700.0, 800.0]
    assert table["paper_mean_m"].tolist() == [122, 25, 8, 4] and table["paper_miss_pct"].tolist() == [12, 6, 4, 2]
    assert (table["exact_hits"] >= 198).all() and (table["max_m"] >= table["mean_m"].abs()).all()
    assert "4467" in (out / "table.tex").read_text() and (out / "manifest.json").exists()
    assert "Altimeter Error" in result.output
    assert_user_error(invoke("altimeter-accuracy", "--experiment", "exp1", "--results-dir", tmp_path), "terrain")
    assert_user_error(invoke("altimeter-accuracy", "--rays", 0, "--results-dir", tmp_path), "--rays")
    assert_user_error(invoke("altimeter-accuracy", "--rays", 10**12, "--results-dir", tmp_path), "memory", "--rays")
    assert_user_error(invoke("altimeter-accuracy", "--max-offset-m", -1, "--results-dir", tmp_path), "--max-offset-m")
    assert_ok(invoke("altimeter-accuracy", "--rays", 100, "--max-offset-m", 500, "--results-dir", tmp_path))
    near = pd.read_csv(tmp_path / "altimeter-accuracy@max_offset_m=500" / "table.csv")
    assert (near["max_m"] <= table["max_m"].max() + 1e-9).all()  # steeper beams: smaller errors
    # a variant with its own map: its own folder, its own terrain in the manifest
    assert_ok(invoke("altimeter-accuracy", "--experiment", "exp3@dtm_seed=1", "--rays", 100, "--results-dir", tmp_path))
    manifest = json.loads((tmp_path / "altimeter-accuracy@dtm_seed=1" / "manifest.json").read_text())
    assert manifest["experiment"] == "exp3@dtm_seed=1" and manifest["terrain"]["path"].endswith("exp3-seed-1.npz")


# ----- bad terrain -----------------------------------------------------------------

def with_terrain(monkeypatch, path, sha, name="exp3"):
    spec = experiments.get(name)
    sensor = spec.sim.observation
    changed = replace(spec, sim=replace(spec.sim, observation=replace(
        sensor, surface=replace(sensor.surface, path=str(path), sha256=sha))))
    monkeypatch.setitem(experiments.REGISTRY, name, changed)
    return changed


@pytest.mark.parametrize("case", ["missing", "truncated", "sha256", "too small"])
def test_bad_terrain_is_refused_before_anything_is_written(tmp_path, monkeypatch, case):
    path = tmp_path / "terrain.npz"
    sha = small_terrain(path)  # what the spec expects
    if case == "missing":
        path.unlink()
    elif case == "truncated":
        path.write_bytes(path.read_bytes()[:300])
        sha = file_sha256(path)
    elif case == "sha256":
        small_terrain(path, value=160.0)  # another map at the same path
    else:
        sha = small_terrain(path, size_m=2000.0)  # 2 km: not the deployment area and the beams
    with_terrain(monkeypatch, path, sha)
    results = tmp_path / "results"
    needle = {"missing": "does not exist", "truncated": "truncated", "sha256": "sha256",
              "too small": "too small"}[case]
    assert_user_error(invoke("train", "exp3", "--policy", "mlp", "--episodes", 30, "--results-dir", results), needle)
    assert not (results / "exp3").exists()
    assert_user_error(invoke("run", "exp3", "--policy", "mlp", "--episodes", 30, "--results-dir", results), needle)
    assert not (results / "exp3").exists()


def test_a_policy_trained_on_another_terrain_is_refused(tmp_path, monkeypatch):
    first, second = tmp_path / "a.npz", tmp_path / "b.npz"
    sha_a, sha_b = small_terrain(first), small_terrain(second, value=170.0)
    results = tmp_path / "results"
    with_terrain(monkeypatch, first, sha_a)
    assert_ok(invoke("train", "exp3", "--policy", "mlp", "--episodes", 30, "--results-dir", results))
    with_terrain(monkeypatch, second, sha_b)
    assert_user_error(invoke("evaluate", "exp3", "-p", "mlp", "-n", 20, "--results-dir", results), "sha256")
    assert not (results / "exp3" / "mlp" / "summary.json").exists()


def test_ranges_in_flight_are_finite_and_within_limits():
    sim = LanderSim(experiments.get("exp3").sim, 64, torch.Generator().manual_seed(3))
    for _ in range(30):
        obs = sim.observe().vector
        assert bool(torch.isfinite(obs).all()) and bool((obs[:, :4] >= 0).all() and (obs[:, :4] <= 10_000).all())
        out = sim.step(torch.tensor([[0.0, 0.0, 0.6]], dtype=F64).expand(len(sim), 3))
        sim.remove(out.done)
        if not len(sim):
            break
    assert math.isfinite(float(obs.sum()))
