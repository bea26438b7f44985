"""Experiment 6: exact ray casts on a shape model (against a sphere's closed form), unit
detection, the frame placement, the LIDAR observation on the real Bennu mesh, bad shape
models, `gnc-meta shape import`, and a tiny exp6 training and evaluation."""

from __future__ import annotations

import gzip
import io as stdio
import json
import math
import sys
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
import trimesh

from gnc_meta import experiments
from gnc_meta.experiments.exp6 import BENNU_RADAR, BENNU_SPC, EXP6, LIDAR_MAX_RANGE_M
from gnc_meta.sim import mesh as mesh_mod
from gnc_meta.sim.mesh import MeshCaster, ShapeError, load_shape, mesh_caster, sha256_of
from gnc_meta.sim.surfaces import PROJECT_ROOT, MeshSurface
from gnc_meta.sim.sensors import altimeter_readings
from tests.cli_helpers import assert_user_error, invoke

F64 = torch.float64
BACKENDS = ["torch"] + (["embree"] if mesh_mod.default_backend() == "embree" else [])


def sphere_ranges(origins: np.ndarray, directions: np.ndarray, radius: float):
    """Closed form: the first t > 0 with |o + t d| = R, and whether the line meets the sphere."""
    b = (origins * directions).sum(-1)
    disc = b**2 - ((origins**2).sum(-1) - radius**2)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return t, disc


# ----- ray casting -----------------------------------------------------------------

@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_cast_on_a_sphere_matches_the_closed_form(backend):
    radius = 100.0
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)  # 5,120 facets, inscribed
    caster = MeshCaster(sphere.vertices, sphere.faces, backend=backend)
    rng = np.random.default_rng(0)
    origins = rng.normal(size=(400, 3))
    origins *= rng.uniform(150.0, 1000.0, (400, 1)) / np.linalg.norm(origins, axis=1, keepdims=True)
    aim = rng.normal(scale=80.0, size=(400, 3)) - origins  # towards points near the centre
    directions = aim / np.linalg.norm(aim, axis=1, keepdims=True)
    ranges, hit = caster.cast(origins, directions)
    t, disc = sphere_ranges(origins, directions, radius)
    impact = np.sqrt(np.maximum((origins**2).sum(-1) - (origins * directions).sum(-1) ** 2, 0.0))
    clear_hit, clear_miss = impact < 0.99 * radius, impact > radius
    assert clear_hit.sum() > 100 and clear_miss.sum() > 20
    assert hit[clear_hit].all() and not hit[clear_miss].any()
    # The facets lie inside the sphere, at most `depth` (their planes' distance) below it,
    # so a ray meets them at most depth / cos(incidence) beyond the sphere.
    depth = radius - np.abs((sphere.face_normals * sphere.triangles_center).sum(-1)).min()
    assert 0 < depth < 0.2
    gap = ranges[clear_hit] - t[clear_hit]
    assert (gap > -1e-3).all() and (gap < depth / np.sqrt(1 - (impact[clear_hit] / radius) ** 2) + 1e-3).all()
    assert np.isinf(ranges[~hit]).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_rays_pointing_away_or_from_inside(backend):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    caster = MeshCaster(sphere.vertices, sphere.faces, backend=backend)
    ranges, hit = caster.cast(np.array([[0.0, 0.0, 200.0], [0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]] * 2))
    assert not hit[0] and math.isinf(ranges[0])  # away from the body
    assert hit[1] and ranges[1] == pytest.approx(50.0, abs=0.1)  # from the centre: the far wall


def test_embree_and_torch_agree_on_the_bennu_mesh():
    if "embree" not in BACKENDS:
        pytest.skip("embreex is not installed")
    mesh, _ = load_shape(BENNU_RADAR.resolved_path(), "km")
    fast = MeshCaster(mesh.vertices, mesh.faces, backend="embree")
    exact = MeshCaster(mesh.vertices, mesh.faces, backend="torch")
    rng = np.random.default_rng(1)
    origins = rng.normal(size=(300, 3))
    origins *= 900.0 / np.linalg.norm(origins, axis=1, keepdims=True)
    aim = rng.normal(scale=200.0, size=(300, 3)) - origins
    directions = aim / np.linalg.norm(aim, axis=1, keepdims=True)
    (r1, h1), (r2, h2) = fast.cast(origins, directions), exact.cast(origins, directions)
    assert (h1 == h2).all() and h1.sum() > 150
    np.testing.assert_allclose(r1[h1], r2[h2], atol=2e-3)  # embree works in float32
    # ray_cast's own path to Embree (float32 straight from torch) gives cast's ranges bit for bit
    n, k = 60, 5
    o, d = torch.from_numpy(origins[:n]), torch.from_numpy(directions[:n * k].reshape(n, k, 3))
    ranges, hit = fast.ray_cast(o, d)
    expected, expected_hit = fast.cast(np.repeat(origins[:n], k, axis=0), directions[:n * k])
    assert torch.equal(hit, torch.from_numpy(expected_hit.reshape(n, k)))
    assert torch.equal(ranges, torch.from_numpy(expected.reshape(n, k)))


# ----- loading, units, placement ------------------------------------------------------

def test_units_are_detected_and_converted_to_metres(tmp_path):
    mesh, units = load_shape(BENNU_RADAR.resolved_path(), "auto", 245.0)
    assert units == "km"
    radius = mesh_mod.mean_radius(mesh)
    assert radius == pytest.approx(244.7, abs=0.5)
    assert len(mesh.faces) == 2692 and mesh.is_watertight
    in_metres = tmp_path / "bennu_m.obj"
    in_metres.write_text(mesh.export(file_type="obj"))
    again, units = load_shape(in_metres, "auto", 245.0)
    assert units == "m" and mesh_mod.mean_radius(again) == pytest.approx(radius, rel=1e-6)
    spc, units = load_shape(BENNU_SPC.resolved_path(), "auto", 245.0)
    assert units == "km" and len(spc.faces) == 12288
    assert mesh_mod.mean_radius(spc) == pytest.approx(244.9, abs=0.5)


def test_committed_shapes_match_their_recorded_sha256():
    for spec in (BENNU_SPC, BENNU_RADAR):
        assert sha256_of(spec.resolved_path()) == spec.sha256
        assert spec.sha256 in (PROJECT_ROOT / "data" / "shapes" / "PROVENANCE.md").read_text()


@pytest.mark.parametrize("surface,pole_m", [(BENNU_SPC, 251.6), (BENNU_RADAR, 253.2)])
def test_the_mesh_pole_is_the_target_and_the_touchdown_plane(surface, pole_m):
    caster = mesh_caster(surface)
    # The surface under the target is z = 0: straight down from 100 m above it reads 100 m.
    ranges, hit = caster.ray_cast(torch.tensor([[0.0, 0.0, 100.0]], dtype=F64),
                                  torch.tensor([[[0.0, 0.0, -1.0]]], dtype=F64))
    assert bool(hit.all()) and float(ranges) == pytest.approx(100.0, abs=1e-3)
    assert float(caster.height_above(torch.zeros(1, 3, dtype=F64))) == pytest.approx(0.0, abs=1e-3)
    # The model's own centre (its origin) is the pole radius below the target.
    mesh, _ = load_shape(surface.resolved_path(), surface.units)
    shift = caster.vertices - mesh.vertices
    np.testing.assert_allclose(shift, np.tile([0.0, 0.0, -pole_m], (len(shift), 1)), atol=0.05)
    # Against the point-mass centre 250 m below the target (exp5's frame), the offset is small.
    assert abs(pole_m - EXP6.sim.asteroid.target_position_m[2]) < 5.0


def test_touchdown_height_is_above_the_real_surface():
    caster = mesh_caster(BENNU_SPC)
    points = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, -2.0], [8.0, -5.0, -0.1]], dtype=F64)
    heights = caster.height_above(points)
    assert float(heights[0]) == pytest.approx(3.0, abs=1e-3) and float(heights[1]) == pytest.approx(-2.0, abs=1e-3)
    ranges, _ = caster.ray_cast(torch.tensor([[8.0, -5.0, 50.0]], dtype=F64), torch.tensor([[[0.0, 0.0, -1.0]]],
                                                                                            dtype=F64))
    assert float(heights[2]) == pytest.approx(-0.1 - (50.0 - float(ranges)), abs=1e-3)


# ----- the LIDAR observation ----------------------------------------------------------

def test_lidar_on_bennu_reads_range_and_doppler():
    sensor = EXP6.sim.observation
    assert sensor.dim == 10 and sensor.max_range_m == LIDAR_MAX_RANGE_M == 2000.0
    caster = mesh_caster(sensor.surface)
    r = torch.tensor([[0.0, 0.0, 100.0], [0.0, 0.0, 100.0], [0.0, 0.0, 100.0]], dtype=F64)
    v = torch.tensor([[0.0, 0.0, -0.1], [0.0, 0.0, 0.1], [0.0, 0.0, 0.0]], dtype=F64)
    obs = altimeter_readings(sensor, caster, r, v)
    ranges, doppler = obs[:, :5], obs[:, 5:]
    # Falling straight down: the centre beam reads the height, the others about h / cos 12 deg.
    assert float(ranges[0, 0]) == pytest.approx(100.0, abs=1e-3)
    np.testing.assert_allclose(ranges[0, 1:].numpy(), 100.0 / math.cos(math.radians(12.0)), rtol=0.1)
    # Doppler -d.v (REFERENCE): the range rate, negative while closing.
    assert float(doppler[0, 0]) == pytest.approx(-0.1, rel=1e-9)
    np.testing.assert_allclose(doppler[0, 1:].numpy(), -0.1 * math.cos(math.radians(12.0)), rtol=1e-9)
    # Rising: every beam looks away from the asteroid and misses: 2000 m, Doppler 0.
    assert (ranges[1] == 2000.0).all() and (doppler[1] == 0.0).all()
    # At rest the centre beam points straight down (no NaN), Doppler 0.
    assert float(ranges[2, 0]) == pytest.approx(100.0, abs=1e-3) and (doppler[2] == 0.0).all()


def test_exp6_observation_from_the_simulator():
    from gnc_meta.sim.lander import LanderSim

    sim = LanderSim(EXP6.sim, 64, torch.Generator().manual_seed(3))
    obs = sim.observe().vector
    assert obs.shape == (64, 10) and bool(torch.isfinite(obs).all())
    ranges, doppler = obs[:, :5], obs[:, 5:]
    assert bool((ranges <= 2000.0).all()) and bool((ranges > 500.0).all())  # 900 to 1100 m from the target
    missed = ranges == 2000.0
    assert bool((doppler[missed] == 0).all()) and bool(missed.any()) and bool((~missed).any())


def test_exp6_constants_follow_the_paper():
    sim = EXP6.sim
    exp5 = experiments.get("exp5").sim
    assert sim.initial.polar_deg == (0.0, 22.5)
    assert sim.asteroid.rotation_radps.low == (-1e-5,) * 3 and sim.asteroid.rotation_radps.high == (1e-5,) * 3
    assert sim.asteroid.srp_mps2 == exp5.asteroid.srp_mps2 and sim.asteroid.mass_kg == exp5.asteroid.mass_kg
    assert replace(sim, initial=exp5.initial, asteroid=exp5.asteroid, observation=exp5.observation) == exp5
    beams = sim.observation.beams
    assert beams.off_boresight_deg == (0.0, 12.0, 12.0, 12.0, 12.0)
    assert sim.observation.pointing.kind == "velocity" and sim.observation.pointing.offset == (0.0, 0.0, 0.0)
    assert EXP6.train_episodes == 60_000 and EXP6.drdv is None
    assert EXP6.policies == ("mlp", "gru1", "gru20", "gru60")
    assert EXP6.paper.position_m["gru60"].mean == 7.9 and EXP6.paper.velocity["mlp"].max == 312.3
    assert EXP6.paper.velocity_unit == "cm/s"


# ----- bad shape models ---------------------------------------------------------------

def write_open_sphere(path):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.245)  # km
    sphere.update_faces(np.arange(len(sphere.faces)) != 0)  # one facet removed: a hole
    path.write_text(sphere.export(file_type="obj"))


@pytest.mark.parametrize("case,expected", [
    ("missing", "not found"), ("corrupt", "cannot read"), ("empty", "no triangles"),
    ("open", "not watertight"), ("units", "wrong units"), ("sha256", "sha256")])
def test_bad_shape_models_are_refused_with_one_line(tmp_path, case, expected):
    path = tmp_path / "shape.obj"
    units, sha = "km", None
    if case == "corrupt":
        path.write_bytes(b"v 1 2\nf 1 2 x\n\x00\xff garbage")
    elif case == "empty":
        path.write_text("# nothing here\n")
    elif case == "open":
        write_open_sphere(path)
    elif case in ("units", "sha256"):
        path.write_bytes(BENNU_RADAR.resolved_path().read_bytes())
        path = path.rename(tmp_path / "shape.tab")
        units = "m" if case == "units" else "km"
        sha = "0" * 64 if case == "sha256" else None
    spec = MeshSurface(path=str(path), sha256=sha or (sha256_of(path) if path.exists() else "0" * 64), units=units)
    with pytest.raises(ShapeError, match=expected) as info:
        mesh_caster(spec)
    assert "\n" not in str(info.value)


def bad_exp6(path, monkeypatch, units="km"):
    """Register exp6 flying over another shape file (sha256 as the file has it)."""
    from gnc_meta.experiments.exp6 import lidar

    surface = MeshSurface(path=str(path), sha256=sha256_of(path) if path.exists() else "0" * 64, units=units)
    monkeypatch.setitem(experiments.REGISTRY, "exp6", replace(EXP6, sim=replace(EXP6.sim, observation=lidar(surface))))


@pytest.mark.parametrize("case", ["missing", "open", "units"])
def test_train_and_evaluate_refuse_a_bad_mesh_and_write_nothing(tmp_path, monkeypatch, case):
    path = tmp_path / "shape.obj"
    if case == "open":
        write_open_sphere(path)
    elif case == "units":
        path.write_bytes(BENNU_RADAR.resolved_path().read_bytes())
    bad_exp6(path, monkeypatch, units="m" if case == "units" else "km")
    results = tmp_path / "results"
    results.mkdir()
    assert_user_error(invoke("train", "exp6", "--policy", "mlp", "--episodes", 30, "--results-dir", results), "shape")
    assert_user_error(invoke("run", "exp6", "--policy", "mlp", "--episodes", 30, "--results-dir", results), "shape")
    assert not list(results.iterdir())


# ----- training and evaluating a tiny policy ------------------------------------------

@pytest.fixture(scope="module")
def tiny_exp6(tmp_path_factory):
    results = tmp_path_factory.mktemp("exp6")
    out = invoke("train", "exp6", "--policy", "mlp", "--episodes", 30, "--results-dir", results)
    assert out.exit_code == 0, out.output
    return results


def test_tiny_exp6_training_and_evaluation(tiny_exp6):
    results = tiny_exp6
    assert (results / "exp6" / "mlp" / "policy.pt").exists()
    out = invoke("evaluate", "exp6", "-p", "mlp", "-n", 12, "--results-dir", results)
    assert out.exit_code == 0, out.output
    row = results / "exp6" / "mlp"
    summary = json.loads((row / "summary.json").read_text())
    assert summary["episodes"] == 12 and "touchdown_height_m" in summary
    episodes = pd.read_csv(stdio.BytesIO(gzip.decompress((row / "episodes.csv.gz").read_bytes())))
    columns = list(episodes.columns)
    assert columns.index("touchdown_height_m") == columns.index("r_f_norm_m") + 1  # beside |r_f|
    # NaN only where the episode stopped beside the asteroid, its vertical missing the mesh.
    above = np.hypot(episodes["r_f_x"], episodes["r_f_y"]) < 200.0
    assert episodes.loc[above, "touchdown_height_m"].notna().all()
    manifest = json.loads((row / "manifest.json").read_text())
    assert manifest["sim"]["observation"]["surface"]["sha256"] == BENNU_SPC.sha256
    table = invoke("table", "exp6", "--results-dir", results)
    assert table.exit_code == 0, table.output
    assert "Experiment 6" in table.output and "touchdown height above the shape model" in table.output
    assert "312.3" in table.output  # the paper's RL max velocity, cm/s


def test_tiny_exp6_trains_the_privileged_gru_critic(tiny_exp6):
    """The exp6 MLP row trains a GRU critic on [v - v_targ, t_go] with its own scaler (REFERENCE);
    policy.pt holds the policy alone, and its contract records the critic in the training identity."""
    from gnc_meta.guidance.networks import load_tensors

    row = tiny_exp6 / "exp6" / "mlp"
    ckpt = load_tensors(row / "checkpoint.pt")
    assert ckpt["ppo"]["value"]["trunk.l1.weight"].shape == (40, 4)
    assert "trunk.l2.weight_hh_l0" in ckpt["ppo"]["value"] and int(ckpt["ppo"]["critic_scaler"]["count"]) > 0
    policy = load_tensors(row / "policy.pt")
    assert policy["policy"]["trunk.l1.weight"].shape == (100, 10) and "critic_scaler" not in policy
    assert (policy["training"]["train"]["critic_input"], policy["training"]["train"]["critic_recurrent"]) == (
        "shaping", True)


def _episodes(directory):
    return pd.read_csv(stdio.BytesIO(gzip.decompress((directory / "episodes.csv.gz").read_bytes())))


def test_test_noise_acts_with_the_trained_noise_on_the_same_episodes(tiny_exp6):
    """`evaluate --test-noise` writes to test-noise/ and leaves the deterministic row as it was;
    the same initial conditions, other touchdowns, the same numbers on a rerun; the manifest and
    summary say which test it was; the table shows both modes, in --csv and --latex too."""
    results, row = tiny_exp6, tiny_exp6 / "exp6" / "mlp"
    assert invoke("evaluate", "exp6", "-p", "mlp", "-n", 12, "--results-dir", results).exit_code == 0
    deterministic = {name: (row / name).read_bytes() for name in ("summary.json", "episodes.csv.gz")}
    out = invoke("evaluate", "exp6", "-p", "mlp", "-n", 12, "--test-noise", "--results-dir", results)
    assert out.exit_code == 0, out.output
    noisy = row / "test-noise"
    assert {name: (row / name).read_bytes() for name in deterministic} == deterministic
    summary = json.loads((noisy / "summary.json").read_text())
    manifest = json.loads((noisy / "manifest.json").read_text())
    assert summary["test_mode"] == "noise" and manifest["test_mode"] == "noise"
    assert manifest["controller"]["noise_seed"] == 0 + 1_000_003
    assert "test_mode" not in json.loads(deterministic["summary.json"])
    a, b = _episodes(row), _episodes(noisy)
    draws = ["r0_x", "r0_y", "r0_z", "v0_x", "mass0_kg", "omega_x"]
    assert set(draws) <= set(a.columns) and a[draws].equals(b[draws])
    assert not a["r_f_norm_m"].equals(b["r_f_norm_m"])
    first = (noisy / "episodes.csv.gz").read_bytes()
    assert invoke("evaluate", "exp6", "-p", "mlp", "-n", 12, "--test-noise", "--results-dir", results).exit_code == 0
    assert (noisy / "episodes.csv.gz").read_bytes() == first  # seeded: reproducible

    table = invoke("table", "exp6", "--csv", "--latex", "--results-dir", results)
    assert table.exit_code == 0, table.output
    assert "tested with the policy's exploration noise" in " ".join(table.output.split())  # unwrapped
    assert "tab:gnc-meta-exp6-position-noise" in table.output
    frame = pd.read_csv(results / "exp6" / "table.csv")
    mlp = frame[frame["policy"] == "mlp"].set_index(["test", "quantity"])
    assert mlp.loc[("noise", "position"), "ours_mean"] == pytest.approx(summary["position_m"]["mean"], rel=1e-5)
    assert mlp.loc[("deterministic", "position"), "ours_mean"] == pytest.approx(
        json.loads(deterministic["summary.json"])["position_m"]["mean"], rel=1e-5)
    assert set(frame["test"]) == {"deterministic", "noise"} and "drdv" not in set(frame["policy"])
    rows = json.loads((results / "exp6" / "table_manifest.json").read_text())["rows"]
    assert set(rows) == {"mlp", "mlp/test-noise"}


def test_learned_policy_test_noise_is_its_trained_gaussian():
    from gnc_meta.guidance.catalog import PolicyId
    from gnc_meta.guidance.networks import LearnedPolicy, ObsScaler, PolicyNet
    from gnc_meta.sim.lander import Observation

    torch.manual_seed(0)
    net = PolicyNet(4, 3, recurrent=False)
    with torch.no_grad():
        net.log_var.copy_(torch.log(torch.tensor([0.01, 0.04, 0.09])))
    policy = LearnedPolicy(net, ObsScaler(4), PolicyId("mlp", None))
    obs = Observation(torch.randn(20_000, 4, dtype=F64), *([None] * 3))
    mean, _ = policy.act(obs, None)
    noisy = [policy.with_test_noise(7).act(obs, None)[0] for _ in range(2)]
    assert torch.equal(noisy[0], noisy[1])  # the same seed, the same draws
    assert torch.allclose((noisy[0] - mean).std(0), torch.tensor([0.1, 0.2, 0.3], dtype=F64), rtol=0.03)
    assert torch.equal(policy.act(obs, None)[0], mean)  # the policy itself stays deterministic


@pytest.mark.parametrize("args, needle", [
    (["exp5", "-p", "drdv"], "DR/DV"),
    (["exp6", "--policy-file", "agent.zip"], "--policy-file"),
])
def test_test_noise_refuses_controllers_without_noise(tmp_path, args, needle):
    assert_user_error(invoke("evaluate", *args, "--test-noise", "--results-dir", tmp_path), "--test-noise", needle)
    assert not any(tmp_path.iterdir())


def test_a_policy_trained_on_another_shape_is_refused(tiny_exp6, monkeypatch):
    from gnc_meta.experiments.exp6 import lidar

    other = replace(EXP6, sim=replace(EXP6.sim, observation=lidar(BENNU_RADAR)))
    monkeypatch.setitem(experiments.REGISTRY, "exp6", other)
    row = tiny_exp6 / "exp6" / "mlp"
    before = sorted(p.name for p in row.iterdir())
    assert_user_error(invoke("evaluate", "exp6", "-p", "mlp", "-n", 5, "--results-dir", tiny_exp6),
                      "shape model with sha256", BENNU_SPC.sha256[:12], BENNU_RADAR.sha256[:12])
    assert sorted(p.name for p in row.iterdir()) == before


# ----- gnc-meta shape import ----------------------------------------------------------

def test_shape_import_converts_checks_and_records(tmp_path):
    out = invoke("shape", "import", BENNU_RADAR.resolved_path(), "--name", "radar", "--out-dir", tmp_path)
    assert out.exit_code == 0, out.output
    record = json.loads((tmp_path / "radar.json").read_text())
    assert record["source_units"] == "km" and record["units"] == "m" and record["facets"] == 2692
    assert record["sha256"] == sha256_of(tmp_path / "radar.obj") and record["source_sha256"] == BENNU_RADAR.sha256
    assert record["sha256"] in out.output and "MeshSurface(" in out.output
    mesh, units = load_shape(tmp_path / "radar.obj", "m")
    assert units == "m" and mesh.is_watertight
    # The same name again is refused; --force replaces it.
    assert_user_error(invoke("shape", "import", BENNU_RADAR.resolved_path(), "--name", "radar", "--out-dir", tmp_path),
                      "exists", "--force")


def test_shape_import_resamples_without_moving_the_surface(tmp_path):
    out = invoke("shape", "import", BENNU_RADAR.resolved_path(), "--name", "fine", "--max-edge-m", 15,
                 "--out-dir", tmp_path)
    assert out.exit_code == 0, out.output
    record = json.loads((tmp_path / "fine.json").read_text())
    assert record["facets"] > 4 * 2692 and record["edge_m"]["max"] <= 15.0 + 1e-6
    coarse, _ = load_shape(BENNU_RADAR.resolved_path(), "km")
    fine, _ = load_shape(tmp_path / "fine.obj", "m")
    origins = np.array([[0.0, 0.0, 600.0], [400.0, 300.0, 500.0], [-700.0, 10.0, 20.0]])
    directions = -origins / np.linalg.norm(origins, axis=1, keepdims=True)
    a = MeshCaster(coarse.vertices, coarse.faces, backend="torch").cast(origins, directions)[0]
    b = MeshCaster(fine.vertices, fine.faces, backend="torch").cast(origins, directions)[0]
    np.testing.assert_allclose(a, b, atol=1e-3)


@pytest.mark.parametrize("args,expected", [
    (["--units", "m"], "wrong units"), (["--radius-m", "5000"], "wrong units"), (["--units", "miles"], "--units"),
    (["--max-edge-m", "0.01"], "facets"), (["--max-edge-m", "-1"], "--max-edge-m"),
    # issue 37: a name too long for its files (today "File name too long") or holding a control character
    (["--name", "a" * 300], "bytes long"), (["--name", "a" * 237], "bytes long"),
    (["--name", "two\nlines"], "control characters"), (["--name", "tab\there"], "control characters"),
    (["--name", "../up"], "plain file name")])
def test_shape_import_bad_options(tmp_path, args, expected):
    assert_user_error(invoke("shape", "import", BENNU_RADAR.resolved_path(), *args, "--out-dir", tmp_path), expected)
    assert not list(tmp_path.iterdir())


def test_shape_import_bad_files(tmp_path):
    open_path = tmp_path / "open.obj"
    write_open_sphere(open_path)
    out_dir = tmp_path / "out"
    assert_user_error(invoke("shape", "import", open_path, "--out-dir", out_dir), "not watertight")
    assert_user_error(invoke("shape", "import", tmp_path / "none.stl", "--out-dir", out_dir), "not found")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat nonsense\n\x00\x01")
    assert_user_error(invoke("shape", "import", tmp_path / "bad.ply", "--out-dir", out_dir), "cannot read")
    assert not out_dir.exists()


# ----- without embreex ------------------------------------------------------------------

def test_without_embreex_a_one_line_notice_and_the_torch_caster(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "embreex", None)  # import embreex now raises ImportError
    monkeypatch.setattr(mesh_mod, "_NOTICE", [])
    assert mesh_mod.default_backend() == "torch"
    assert mesh_mod.default_backend() == "torch"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install embreex" in err
