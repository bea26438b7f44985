"""exp6-authors: the authors' exp6 training problem (REFERENCE), every item of it an exp6 option
that `exp6@KEY=VALUE` sets alone (so each can be ablated), each taking effect in the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gnc_meta import experiments
from gnc_meta.experiments.exp6 import AUTHORS_EXP6, EXP6
from gnc_meta.experiments.variants import SIM_OPTIONS, variant
from gnc_meta.sim.casters import make_surface
from gnc_meta.sim.lander import LanderSim
from tests.cli_helpers import assert_ok, assert_user_error, invoke

N = 400


def _sim(name: str, n: int = N, seed: int = 0) -> LanderSim:
    return LanderSim(experiments.get_variant(name).sim, n, torch.Generator().manual_seed(seed))


def _only(key: str) -> str:
    """The exp6 variant with the authors' value of one item."""
    return variant(EXP6, **{key: AUTHORS_EXP6[key]}).name


def test_exp6_authors_is_exp6_with_every_item_and_each_item_is_an_option():
    authors = experiments.get("exp6-authors")
    assert set(AUTHORS_EXP6) == set(EXP6.options) == set(authors.options)
    assert authors.sim == variant(EXP6, **AUTHORS_EXP6).sim and authors.training_sim == authors.sim
    assert (authors.critic_input, authors.critic_recurrent, authors.test_modes) == (
        EXP6.critic_input, EXP6.critic_recurrent, EXP6.test_modes)
    assert authors.policies == ("mlp", "gru20", "gru60") and authors.train_episodes == 60_000
    # REFERENCE's values, as written there.
    assert AUTHORS_EXP6["heading_error_deg"] == math.degrees(math.pi / 16)
    assert AUTHORS_EXP6["polar_max_deg"] == math.degrees(math.pi / 8)
    assert AUTHORS_EXP6["beam_offset_deg"] == math.degrees(math.pi / 32)
    assert (AUTHORS_EXP6["speed"], AUTHORS_EXP6["mass"], AUTHORS_EXP6["isp"]) == ((0.35, 0.5), (450.0, 500.0), 210.0)
    assert (AUTHORS_EXP6["shaping_v0"], AUTHORS_EXP6["shaping_tau"], AUTHORS_EXP6["doppler"]) == (1.0, 300.0, "radial")
    assert AUTHORS_EXP6["rotation"] == AUTHORS_EXP6["srp"] == AUTHORS_EXP6["gravity_scale"] == 0.0
    assert AUTHORS_EXP6["plane_clearance_m"] == 5.0


# The paper's mesh placement (its pole point on the plane) is no clearance value to put back.
@pytest.mark.parametrize("key", [k for k in AUTHORS_EXP6 if k != "plane_clearance_m"])
def test_one_item_changes_only_its_part_and_can_be_put_back(key):
    """exp6@KEY=authors' value changes exp6 (unless the paper has the same value) and the name is
    read back; exp6-authors@KEY=paper's value undoes that item alone."""
    one = experiments.get_variant(_only(key))
    same_as_paper = key in ("polar_max_deg", "mass")  # REFERENCE's values equal the paper's exp6
    assert (one.sim == EXP6.sim) is same_as_paper
    others = {k: v for k, v in AUTHORS_EXP6.items() if k != key}
    undone = experiments.get_variant(f"exp6-authors@{key}={SIM_OPTIONS[key].text(_paper_value(key))}")
    assert undone.sim == variant(EXP6, **others).sim


def _paper_value(key: str):
    sim = EXP6.sim
    return {"speed": sim.initial.speed_mps, "heading_error_deg": sim.initial.heading_error_deg[1],
            "polar_max_deg": sim.initial.polar_deg[1], "mass": sim.initial.mass_kg,
            "rotation": sim.asteroid.rotation_radps.high[0], "srp": sim.asteroid.srp_mps2.high[0],
            "gravity_scale": 1.0, "shaping_v0": sim.shaping.v0_mps, "shaping_tau": sim.shaping.tau1_s,
            "isp": sim.vehicle.isp_s, "doppler": sim.observation.doppler,
            "beam_offset_deg": max(sim.observation.beams.off_boresight_deg)}[key]


def test_initial_speed_and_heading_items():
    sim = _sim(_only("speed"))
    speed = sim.rows.params.v0.norm(dim=-1)
    assert float(speed.min()) >= 0.35 and float(speed.max()) <= 0.5
    sim = _sim(_only("heading_error_deg"))
    r, v = sim.rows.params.r0, sim.rows.params.v0
    cos = (-r * v).sum(-1) / (r.norm(dim=-1) * v.norm(dim=-1))
    heading = torch.rad2deg(torch.arccos(cos.clamp(-1, 1)))
    assert float(heading.max()) <= 11.25 + 1e-9 and float(heading.max()) > 9.0
    assert float(torch.rad2deg(torch.arccos(_paper_cos(_sim("exp6")))).max()) > 30.0


def _paper_cos(sim):
    r, v = sim.rows.params.r0, sim.rows.params.v0
    return ((-r * v).sum(-1) / (r.norm(dim=-1) * v.norm(dim=-1))).clamp(-1, 1)


def test_polar_angle_and_mass_items():
    r = _sim("exp6@polar_max_deg=10").rows.params.r0
    polar = torch.rad2deg(torch.arccos(r[:, 2] / r.norm(dim=-1)))
    assert float(polar.max()) <= 10.0 + 1e-9 and float(polar.max()) > 8.0
    m = _sim("exp6@mass=460..470").rows.params.mass0
    assert float(m.min()) >= 460.0 and float(m.max()) <= 470.0


@pytest.mark.parametrize("key", ["rotation", "srp", "gravity_scale"])
def test_disturbance_items_switch_off_their_force(key):
    """With rotation, SRP and gravity all off, an unpowered lander moves in a straight line;
    each of them alone bends it."""
    def drift(name):
        sim = _sim(name, 20)
        v0 = sim.rows.state.v.clone()
        sim.step(torch.zeros(20, 3, dtype=torch.float64))
        return float((sim.rows.state.v - v0).norm(dim=-1).max())

    free = ",".join(f"{k}={SIM_OPTIONS[k].text(AUTHORS_EXP6[k])}" for k in ("rotation", "srp", "gravity_scale"))
    assert drift(f"exp6@{free}") == 0.0
    others = ",".join(f"{k}=0" for k in ("rotation", "srp", "gravity_scale") if k != key)
    assert drift(f"exp6@{others}") > 0.0  # only this one's force left
    params = _sim(_only(key)).rows.params
    value = {"rotation": params.omega, "srp": params.env_accel, "gravity_scale": params.asteroid_mass_kg}[key]
    assert float(value.abs().max()) == 0.0


def test_shaping_items():
    sim = _sim(_only("shaping_v0"))
    assert torch.equal(sim.rows.params.shaping_speed, torch.full((N,), 1.0, dtype=torch.float64))
    # v - v_targ with v_targ = -v_o r_hat (1 - exp(-t_go / tau)): tau 300 s instead of 250 s.
    paper, longer = (LanderSim(experiments.get_variant(n).sim, N, torch.Generator().manual_seed(0), privileged="shaping")
                     for n in ("exp6", _only("shaping_tau")))
    a, b = paper.observe().privileged, longer.observe().privileged
    st, v0 = paper.rows.state, paper.rows.params.shaping_speed
    t_go = a[:, 3]
    for tau, features in ((250.0, a), (300.0, b)):
        v_targ = -v0[:, None] * st.r / st.r.norm(dim=-1, keepdim=True) * (1 - torch.exp(-t_go / tau))[:, None]
        assert torch.allclose(features[:, :3], st.v - v_targ, atol=1e-12)


def test_isp_item():
    def burned(name):
        sim = _sim(name, 4)
        m0 = sim.rows.state.m.clone()
        sim.step(torch.ones(4, 3, dtype=torch.float64))  # every thruster on
        return m0 - sim.rows.state.m

    assert torch.allclose(burned(_only("isp")) * 210.0, burned("exp6") * 225.0, rtol=1e-12)


def test_radial_doppler_item():
    """-(r_a . v) / range for every beam that hits, r_a from the shape model's centre; 0 on a miss."""
    spec = experiments.get_variant(_only("doppler")).sim
    sim = LanderSim(spec, N, torch.Generator().manual_seed(1))
    obs, st = sim.observe().vector, sim.rows.state
    centre = torch.tensor(make_surface(spec.observation.surface).centre, dtype=torch.float64)
    assert float(centre[2]) == pytest.approx(-251.56, abs=0.01)  # the pole placement: the model 251.6 m down
    ranges, doppler = obs[:, :5], obs[:, 5:]
    hit = ranges < 2000.0
    expected = -((st.r - centre) * st.v).sum(-1, keepdim=True) / ranges
    assert hit.sum() > 100
    assert torch.allclose(doppler[hit], expected.expand_as(ranges)[hit], rtol=1e-12)
    assert float(doppler[~hit].abs().max()) == 0.0
    paper = LanderSim(EXP6.sim, N, torch.Generator().manual_seed(1)).observe().vector
    assert torch.equal(paper[:, :5], ranges) and not torch.allclose(paper[:, 5:][hit], doppler[hit])


def test_beam_offset_item():
    spec = experiments.get_variant(_only("beam_offset_deg")).sim.observation
    boresight = torch.tensor([[0.0, 0.0, -1.0], [0.6, 0.0, -0.8]], dtype=torch.float64)
    d = spec.beams.directions(boresight)
    angles = torch.rad2deg(torch.arccos((d * boresight[:, None]).sum(-1).clamp(-1, 1)))
    assert torch.allclose(angles, torch.tensor([0.0] + [180 / 32] * 4, dtype=torch.float64).expand(2, 5), atol=1e-6)
    assert spec.beams.beams == 5 and spec.dim == 10


def test_plane_clearance_item():
    """The model lowered so that its highest vertex is 5 m under the touchdown plane: a beam
    straight down from above the target reads 5 m more than the vertex top's height above it."""
    paper = make_surface(EXP6.sim.observation.surface)
    spec = experiments.get_variant(_only("plane_clearance_m")).sim.observation.surface
    lowered = make_surface(spec)
    assert lowered.top_z == pytest.approx(-5.0, abs=1e-9)
    assert lowered.centre[2] == pytest.approx(paper.centre[2] - 5.0 - paper.top_z, abs=1e-9)
    origin = torch.tensor([[0.0, 0.0, 100.0]], dtype=torch.float64)
    down = torch.tensor([[[0.0, 0.0, -1.0]]], dtype=torch.float64)
    drop = float(lowered.ray_cast(origin, down)[0] - paper.ray_cast(origin, down)[0])
    assert drop == pytest.approx(5.0 + paper.top_z, abs=1e-3)
    assert float(lowered.ray_cast(origin, down)[0]) > 105.0  # ranges never fall below the clearance


def test_list_shows_exp6_authors_and_run_offers_each_item():
    out = assert_ok(invoke("list"))
    assert "exp6-authors" in out.output
    helps = assert_ok(invoke("run", "exp6", "--help")).output
    for key in AUTHORS_EXP6:
        assert "--" + key.replace("_", "-") in helps


@pytest.mark.parametrize("name, needle", [
    ("exp6@speed=0.5", "LOW..HIGH"),
    ("exp6@speed=0.5..0.35", "LOW <= HIGH"),
    ("exp6@speed=-1..0.5", "speed"),
    ("exp6@doppler=sideways", "beam, radial"),
    ("exp6@beam_offset_deg=0", "beam_offset_deg"),
    ("exp6@mass=abc..1", "LOW..HIGH"),
])
def test_bad_item_values_are_one_line(tmp_path, name, needle):
    assert_user_error(invoke("table", name, "--results-dir", tmp_path), needle)
    assert not any(tmp_path.iterdir())


def test_run_flag_takes_a_range_and_a_choice(tmp_path):
    assert_user_error(invoke("run", "exp6", "--speed", "0.5..0.1", "--results-dir", tmp_path), "--speed")
    assert_user_error(invoke("run", "exp6", "--doppler", "up", "--results-dir", tmp_path), "--doppler")
    assert not any(tmp_path.iterdir())
    assert np.isclose(variant(EXP6, speed="0.35..0.5").sim.initial.speed_mps, (0.35, 0.5)).all()
