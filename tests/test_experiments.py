"""The experiment registry: every experiment runs, the constants match the paper, and the
paper's tables are complete (and in the paper's units)."""

from __future__ import annotations

import math

import pytest
import torch
from typer.testing import CliRunner

from gnc_meta import evaluation, experiments
from gnc_meta.cli.main import app
from gnc_meta.experiments import (
    ASTEROID,
    EXP1,
    EXP2,
    EXP4,
    EXP5,
    MARS,
    MARS_GRAVITY,
    REGISTRY,
)
from gnc_meta.guidance.drdv import DrdvController
from gnc_meta.reporting import tables
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.sensors import StateFeatures

ALL = sorted(REGISTRY)
# Mars experiments observing the state (exp3's radar experiments observe altimeter beams).
MARS_NAMES = [n for n in ALL if REGISTRY[n].sim.asteroid is None and isinstance(REGISTRY[n].sim.observation, StateFeatures)]
RADAR_NAMES = [n for n in ALL if REGISTRY[n].sim.asteroid is None and n not in MARS_NAMES]
ASTEROID_NAMES = [n for n in ALL if REGISTRY[n].sim.asteroid is not None]
PAPER_ASTEROID_NAMES = [n for n in ASTEROID_NAMES if n != "exp6-authors"]  # its own constants: test_exp6_authors.py


def test_registry_has_the_paper_experiments():
    assert {"mars", "exp1", "exp2", "exp4", "mars-gravity", "asteroid", "exp5"} <= set(REGISTRY)
    assert set(MARS_NAMES) == {"mars", "exp1", "exp2", "exp4", "mars-gravity"}
    assert set(RADAR_NAMES) == {"exp3", "exp3-pointing", "exp3-pointing-south", "exp3-exact", "exp3-pointing-exact"}
    assert set(ASTEROID_NAMES) == {"asteroid", "exp5", "exp6", "exp6-radar", "exp6-authors"}
    for name, spec in REGISTRY.items():
        assert spec.name == name
        assert spec.description and spec.policies


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("which", ["sim", "training_sim"])
def test_smoke(name, which):
    spec = REGISTRY[name]
    sim_spec = getattr(spec, which)
    sim = LanderSim(sim_spec, 8, torch.Generator().manual_seed(5))
    controller = DrdvController(spec.drdv) if spec.drdv is not None else None
    for _ in range(40):
        obs = sim.observe()
        assert obs.vector.shape == (8, sim_spec.obs_dim)
        assert bool(torch.isfinite(obs.vector).all()), obs.vector
        if controller is not None:
            action, _ = controller.act(obs, None)
        else:
            action = torch.zeros(8, 3, dtype=torch.float64)
        assert bool(torch.isfinite(action).all())
        out = sim.step(action)
        for stream in (out.reward_shaping, out.reward_terminal, out.thrust):
            assert bool(torch.isfinite(stream).all())
        rows = sim.rows
        for state in (rows.state.r, rows.state.v, rows.state.m, rows.state.t):
            assert not bool(torch.isnan(state).any())
        assert bool((rows.state.m > 0).all())
        if bool(out.done.all()):
            break


@pytest.mark.parametrize("name", ALL)
def test_smoke_zero_action(name):
    """A zero command (Mars: T_min straight up; asteroid: thrusters off) stays finite too."""
    sim_spec = REGISTRY[name].sim
    sim = LanderSim(sim_spec, 8, torch.Generator().manual_seed(6))
    for _ in range(40):
        out = sim.step(torch.zeros(8, 3, dtype=torch.float64))
        assert bool(torch.isfinite(sim.observe().vector).all())
        assert bool(torch.isfinite(out.reward_shaping).all())
        assert not bool(torch.isnan(sim.rows.state.r).any() or torch.isnan(sim.rows.state.v).any())


def test_unknown_experiment_lists_every_name():
    with pytest.raises(experiments.UnknownExperiment) as info:
        experiments.get("exp99")
    message = str(info.value)
    assert "exp99" in message
    for name in REGISTRY:
        assert name in message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("name", [n for n in ALL if REGISTRY[n].paper is not None])
def test_paper_tables_cover_every_policy(name):
    spec = REGISTRY[name]
    paper = spec.paper
    assert paper.position_caption and paper.velocity_caption
    assert paper.velocity_unit in tables.VELOCITY_SCALE
    # The paper's tables have a row for every policy we list; the nominal Mars
    # reference (printed by the authors' implementation, not a paper table) has only some.
    reported = {"drdv", "gru60"} if name == "mars" else set(spec.policies)
    for policy in reported:
        assert policy in paper.position_m, (name, policy)
        assert policy in paper.velocity, (name, policy)
    assert set(paper.position_m) == set(paper.velocity)
    assert set(paper.position_m) <= set(spec.policies)
    for stat in [*paper.position_m.values(), *paper.velocity.values()]:
        assert 0 <= stat.mean <= stat.max and stat.sigma >= 0


def test_which_experiments_have_tables():
    assert {n for n in ALL if REGISTRY[n].paper is not None} == {"mars", "exp1", "exp2", "exp4", "asteroid", "exp5",
                                                                 "exp6", "exp3", "exp3-pointing"}


# ----- constants -------------------------------------------------------------

@pytest.mark.parametrize("name", MARS_NAMES)
def test_mars_nominal_constants(name):
    spec = REGISTRY[name]
    for sim in {id(spec.sim): spec.sim, id(spec.training_sim): spec.training_sim}.values():
        assert sim.gravity_mps2 == (0.0, 0.0, -3.7114)
        assert sim.vehicle.thrust_min_n == 2000.0
        assert sim.vehicle.g_ref_mps2 == 9.8
        assert sim.integration.dt_s == 0.05 and sim.integration.nav_period_s == 0.2
        assert sim.integration.substeps == 4
        assert sim.disturbance_mps2.low == (-0.2,) * 3 and sim.disturbance_mps2.high == (0.2,) * 3
        assert sim.initial.mass_kg.low == (1800.0,) and sim.initial.mass_kg.high == (2200.0,)
        assert sim.observation.altitude and sim.pulsed is None and sim.asteroid is None
        assert sim.reward.r_lim_m == 5.0 and sim.reward.v_lim_mps == 2.0
        assert sim.shaping.tau1_s == 20.0 and sim.shaping.tau2_s == 100.0
        if name != "exp1":
            assert sim.vehicle.thrust_max_n == 15000.0
        if name != "exp2":
            assert sim.vehicle.isp_s == 225.0


def test_mars_nominal():
    sim = MARS.sim
    assert sim.vehicle.thrust_max_n == 15000.0 and sim.vehicle.isp_s == 225.0
    assert sim.engine_failure.probability == 0.0
    assert sim.bias.position is None and sim.bias.velocity is None
    assert MARS.drdv.gravity_mps2 == (0.0, 0.0, -3.7114) and MARS.drdv.thrust_max_n == 15000.0


def test_exp1_constants():
    test, train = EXP1.sim, EXP1.training_sim
    assert test.vehicle.thrust_max_n == 24000.0 == train.vehicle.thrust_max_n
    assert test.engine_failure.probability == 0.5 == train.engine_failure.probability
    assert test.engine_failure.lateral_factor == 2.5
    assert train.engine_failure.lateral_factor == 2.0
    assert test.engine_failure.vertical_factor == 1.5 == train.engine_failure.vertical_factor
    assert EXP1.drdv.thrust_max_n == 24000.0


def test_exp2_constants():
    assert EXP2.sim.vehicle.isp_s == pytest.approx(37.5)
    assert EXP2.sim.vehicle.nominal_wet_mass_kg == 2000.0 and EXP2.sim.vehicle.dry_mass_kg == 200.0
    assert EXP2.sim.engine_failure.probability == 0.0


def test_exp4_constants():
    bias = EXP4.sim.bias
    for box in (bias.position, bias.velocity):
        assert box.low == (-0.1,) * 3 and box.high == (0.1,) * 3
    assert bias.mode == "per_axis"


def test_mars_gravity_constants():
    assert MARS_GRAVITY.sim.gravity_z_mps2.low == (-4.0,)
    assert MARS_GRAVITY.sim.gravity_z_mps2.high == (4.0,)
    assert MARS_GRAVITY.drdv.gravity_mps2 == (0.0, 0.0, -3.7114)


@pytest.mark.parametrize("name", PAPER_ASTEROID_NAMES)
def test_asteroid_constants(name):
    spec = REGISTRY[name]
    sim = spec.sim
    assert sim.integration.dt_s == 2.0 and sim.integration.nav_period_s == 6.0
    assert sim.integration.substeps == 3
    assert sim.shaping.tau1_s == 250.0 and sim.shaping.v0_mps == 0.5 and not sim.shaping.piecewise
    assert sim.reward.r_lim_m == 1.0 and sim.reward.v_lim_mps == 0.2
    assert sim.reward.glideslope_min_deg is None
    assert sim.reward.alpha == -1.0 and sim.reward.bonus == 10.0
    assert sim.pulsed.thrust_n == 2.0
    assert sim.vehicle.isp_s == 225.0 and sim.vehicle.g_ref_mps2 == 9.8
    assert sim.vehicle.nominal_wet_mass_kg == 500.0
    assert sim.termination.time_limit_s == 5000.0
    ast = sim.asteroid
    assert ast.target_position_m == (0.0, 0.0, 250.0)
    assert ast.attractive
    assert ast.mass_kg.low == (2e10,) and ast.mass_kg.high == (2e11,)
    assert ast.gravitational_constant == pytest.approx(6.674e-11)
    assert sim.gravity_mps2 == (0.0, 0.0, 0.0)
    assert sim.disturbance_mps2.low == (0.0,) * 3 and sim.disturbance_mps2.high == (0.0,) * 3
    ic = sim.initial
    lidar = name.startswith("exp6")  # observes LIDAR beams on a shape model (tests/test_exp6.py)
    assert ic.distance_m == (900.0, 1100.0) and ic.polar_deg == ((0.0, 22.5) if lidar else (0.0, 45.0))
    assert ic.azimuth_deg == (-180.0, 180.0) and ic.heading_error_deg == (-45.0, 45.0)
    assert ic.speed_mps == (0.05, 0.10) and ic.mass_kg == (450.0, 500.0)
    if lidar:  # no DR/DV row: the paper compares none with sensor-output observations
        assert sim.obs_dim == 10 and spec.drdv is None
    else:
        assert not sim.observation.altitude
        assert spec.drdv is not None and spec.drdv.thrust_max_n == 2.0 and not spec.drdv.gravity_in_command
    assert spec.paper is None or spec.paper.velocity_unit == "cm/s"


def test_exp5_disturbances():
    ast = EXP5.sim.asteroid
    assert ast.rotation_radps.low == (-1e-3,) * 3 and ast.rotation_radps.high == (1e-3,) * 3
    assert ast.srp_mps2.low == (-1e-6,) * 3 and ast.srp_mps2.high == (1e-6,) * 3


def test_asteroid_ideal_has_no_disturbances():
    ast = ASTEROID.sim.asteroid
    for box in (ast.rotation_radps, ast.srp_mps2):
        assert box.low == (0.0,) * 3 and box.high == (0.0,) * 3


# ----- asteroid tables in cm/s ---------------------------------------------

@pytest.mark.parametrize("name", ALL)
def test_velocity_unit_follows_the_body(name):
    """Asteroid tables print cm/s as the paper's do, also where the paper has no table
    (exp6-authors, exp6-radar); Mars tables m/s."""
    spec = REGISTRY[name]
    assert spec.velocity_unit == ("cm/s" if spec.sim.asteroid else "m/s")

def test_asteroid_velocity_table_in_cm_per_s(tmp_path):
    result = CliRunner().invoke(app, ["evaluate", "asteroid", "--policy", "drdv", "--episodes", "50",
                                      "--results-dir", str(tmp_path)])
    assert result.exit_code == 0, (result.output, result.exception)
    summary = tables.load_summary(tmp_path / "asteroid" / "drdv")
    assert summary["episodes"] == 50
    position, velocity = tables.build(ASTEROID, tmp_path)
    assert position.quantity == "position" and position.unit == "m"
    assert velocity.quantity == "velocity" and velocity.unit == "cm/s"
    assert "cm/s" in velocity.caption
    row = velocity.frame.loc["drdv"]
    assert math.isclose(row["ours_mean"], 100 * summary["velocity_mps"]["mean"], rel_tol=1e-12)
    assert math.isclose(row["ours_max"], 100 * summary["velocity_mps"]["max"], rel_tol=1e-12)
    assert row["paper_mean"] == ASTEROID.paper.velocity["drdv"].mean
    assert math.isclose(position.frame.loc["drdv", "ours_mean"], summary["position_m"]["mean"], rel_tol=1e-12)
    assert velocity.decimals == 1


@pytest.mark.parametrize("name", [n for n in ALL if REGISTRY[n].paper is not None])
def test_paper_cells_compare_at_the_printed_decimals(name):
    """A summary equal to the paper's row matches all four cells (mean and max of |r_f| and
    |v_f|); one above it in one cell by more than half the paper's last printed digit matches
    three; one above it by less than half that digit still matches all four."""
    spec = REGISTRY[name]
    paper = spec.paper
    unit_scale = tables.VELOCITY_SCALE[paper.velocity_unit]
    assert tables.printed_decimals(1.16) == 2 and tables.printed_decimals(0.3) == 1 == tables.printed_decimals(2.0)
    for policy in set(paper.position_m) & set(paper.velocity):
        r, v = paper.position_m[policy], paper.velocity[policy]
        digit_r, digit_v = 10.0 ** -tables.printed_decimals(r.max), 10.0 ** -tables.printed_decimals(v.mean)

        def summary(dr_max=0.0, dv_mean=0.0):
            return {"position_m": {"mean": r.mean, "sigma": r.sigma, "max": r.max + dr_max},
                    "velocity_mps": {"mean": (v.mean + dv_mean) / unit_scale, "sigma": v.sigma / unit_scale,
                                     "max": v.max / unit_scale}}
        assert tables.paper_cells(spec, policy, summary()) == (4, 4)
        assert tables.paper_cells(spec, policy, summary(0.4 * digit_r, 0.4 * digit_v)) == (4, 4)
        assert tables.paper_cells(spec, policy, summary(dr_max=0.6 * digit_r)) == (3, 4)
        assert tables.paper_cells(spec, policy, summary(dv_mean=0.6 * digit_v)) == (3, 4)
    assert tables.paper_cells(spec, "no-such-row", summary()) == (0, 0)
