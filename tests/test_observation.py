"""The observation interface (spec -> pure observer), the sensor interfaces exp3 / exp6 will
fill (surfaces answering batched ray casts, beam patterns, pointing laws), reward terms and
outcomes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from gnc_meta import experiments
from gnc_meta.evaluation import run_episodes
from gnc_meta.guidance.drdv import DrdvController
from gnc_meta.sim.casters import make_surface
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.observation import make_observer
from gnc_meta.sim.reward import TERM_NAMES, Outcome
from gnc_meta.sim.sensors import (
    LIDAR_FIVE,
    NADIR,
    RADAR_FOUR,
    AltimeterSpec,
    BeamPattern,
    PointingLaw,
)
from gnc_meta.sim.shaping import target_velocity
from gnc_meta.sim.surfaces import FlatPlane

F64 = torch.float64


def gen(seed):
    return torch.Generator().manual_seed(seed)


def unit(x):
    return x / x.norm(dim=-1, keepdim=True)


@pytest.mark.parametrize("name", list(experiments.REGISTRY))
def test_obs_dim_comes_from_the_observation_spec(name):
    sim_spec = experiments.get(name).sim
    sim = LanderSim(sim_spec, 6, gen(0))
    assert sim_spec.obs_dim == sim_spec.observation.dim == sim.observe().vector.shape[1]


@pytest.mark.parametrize("name", list(experiments.REGISTRY))
def test_observer_is_a_pure_function_of_state_params_and_estimate(name):
    spec = experiments.get(name).sim
    sim = LanderSim(spec, 8, gen(1))
    observer = make_observer(spec)
    nav = sim.estimate()
    before = sim.rows.state.r.clone()
    a = observer(sim.rows.state, sim.rows.params, nav)
    b = observer(sim.rows.state, sim.rows.params, nav)
    assert torch.equal(a, b) and torch.equal(sim.rows.state.r, before)
    if isinstance(spec.observation, AltimeterSpec):
        return  # beam readings: written out in tests/test_exp6.py
    # The paper's features, written out here from the estimate.
    v_targ, t_go = target_velocity(nav.r, nav.v, sim.rows.params.shaping_speed, spec.shaping)
    parts = [nav.v - v_targ] + ([nav.r[:, 2:3]] if spec.observation.altitude else []) + [t_go[:, None]]
    assert torch.equal(a, torch.cat(parts, dim=-1))


def test_unknown_observation_spec_is_refused_with_the_known_ones():
    class Sonar:
        dim = 1

    spec = replace(experiments.get("mars").sim, observation=Sonar())
    with pytest.raises(TypeError, match="StateFeatures"):
        make_observer(spec)
    with pytest.raises(TypeError, match="FlatPlane"):
        make_surface(Sonar())


# ----- surfaces --------------------------------------------------------------
def test_flat_plane_ray_cast_ranges_and_hits():
    plane = FlatPlane(height_m=10.0)
    origins = torch.tensor([[0.0, 0.0, 110.0], [5.0, -3.0, 60.0]], dtype=F64)  # (N, 3)
    angle = math.radians(30.0)
    directions = torch.tensor([
        [[0, 0, -1], [math.sin(angle), 0, -math.cos(angle)], [1, 0, 0], [0, 0, 1]],
        [[0, 0, -1], [0, math.sin(angle), -math.cos(angle)], [0, 1, 0], [0, 0, 1]],
    ], dtype=F64)  # (N, K, 3)
    ranges, hit = plane.ray_cast(origins, directions)
    assert ranges.shape == hit.shape == (2, 4)
    np.testing.assert_array_equal(hit.numpy(), [[True, True, False, False]] * 2)
    heights = np.array([100.0, 50.0])
    np.testing.assert_allclose(ranges[:, 0].numpy(), heights, rtol=1e-15)
    np.testing.assert_allclose(ranges[:, 1].numpy(), heights / math.cos(angle), rtol=1e-14)
    assert torch.isinf(ranges[~hit]).all()
    # The hit point lies on the plane.
    points = origins[:, None] + ranges[:, :2, None] * directions[:, :2]
    np.testing.assert_allclose(points[..., 2].numpy(), 10.0, atol=1e-12)


# ----- beams and pointing ------------------------------------------------------
@pytest.mark.parametrize("pattern", [RADAR_FOUR, LIDAR_FIVE, BeamPattern((5.0, 40.0), (10.0, 200.0))])
def test_beam_pattern_directions_keep_their_angle_to_the_boresight(pattern):
    boresight = unit(torch.randn(50, 3, generator=gen(2), dtype=F64))
    boresight[0] = torch.tensor([1.0, 0.0, 0.0], dtype=F64)  # along the azimuth reference
    d = pattern.directions(boresight)
    assert d.shape == (50, pattern.beams, 3)
    np.testing.assert_allclose(d.norm(dim=-1).numpy(), 1.0, atol=1e-14)
    cos = (d * boresight[:, None]).sum(-1)
    np.testing.assert_allclose(cos.numpy(), np.broadcast_to(np.cos(np.radians(pattern.off_boresight_deg)), cos.shape),
                               atol=1e-14)


def test_four_radar_beams_are_symmetric_about_the_boresight():
    boresight = unit(torch.tensor([[0.3, -0.2, -1.0]], dtype=F64))
    d = RADAR_FOUR.directions(boresight)[0]
    # Opposite azimuths: their sum points along the boresight.
    mean = d.sum(0) / 4
    np.testing.assert_allclose(unit(mean[None])[0].numpy(), boresight[0].numpy(), atol=1e-14)
    assert float((d[0] * d[2]).sum()) == pytest.approx(math.cos(math.radians(45.0)), abs=1e-14)


def test_pointing_laws():
    r = torch.tensor([[300.0, -400.0, 1200.0]], dtype=F64)
    v = torch.tensor([[-3.0, 4.0, -12.0]], dtype=F64)
    torch.testing.assert_close(PointingLaw("velocity").boresight(r, v), unit(v), rtol=0, atol=1e-15)
    torch.testing.assert_close(PointingLaw("target").boresight(r, v), unit(-r), rtol=0, atol=1e-15)
    torch.testing.assert_close(NADIR.boresight(r, v), torch.tensor([[0.0, 0.0, -1.0]], dtype=F64))
    authors = PointingLaw("velocity", (-0.25, 0.0, -1.0)).boresight(r, v)  # exp3, REFERENCE
    torch.testing.assert_close(authors, unit(unit(v) + torch.tensor([-0.25, 0.0, -1.0], dtype=F64)))
    with pytest.raises(ValueError, match="kind"):
        PointingLaw("sideways")


def test_altimeter_over_a_flat_plane_as_the_policy_observation():
    sensor = AltimeterSpec(beams=RADAR_FOUR, pointing=NADIR, surface=FlatPlane(0.0), max_range_m=10_000.0)
    spec = replace(experiments.get("mars").sim, observation=sensor)
    sim = LanderSim(spec, 20, gen(3))
    obs = sim.observe().vector
    assert spec.obs_dim == 8 and obs.shape == (20, 8)
    z = sim.rows.state.r[:, 2:3]
    np.testing.assert_allclose(obs[:, :4].numpy(), np.broadcast_to(z / math.cos(math.pi / 8), (20, 4)), rtol=1e-13)
    d = RADAR_FOUR.directions(NADIR.boresight(sim.rows.state.r, sim.rows.state.v))
    doppler = -(d * sim.rows.state.v[:, None]).sum(-1)
    np.testing.assert_allclose(obs[:, 4:].numpy(), doppler.numpy(), rtol=1e-13)
    # A beam that misses (pointing up) reads the maximum range and Doppler 0.
    up = replace(sensor, pointing=PointingLaw("fixed", (0.0, 0.0, 1.0)))
    missed = LanderSim(replace(spec, observation=up), 5, gen(3)).observe().vector
    assert (missed[:, :4] == 10_000.0).all() and (missed[:, 4:] == 0.0).all()
    # The simulator steps with it like with any other observation.
    out = sim.step(torch.tensor([[0.0, 0.0, 0.3]], dtype=F64).expand(20, 3))
    assert out.reward_shaping.shape == (20,)


# ----- reward terms and outcomes -----------------------------------------------
def test_outcome_integers_and_labels_are_the_stored_ones():
    # episodes.csv.gz and summary.json store these labels; checkpoints and results compare them.
    assert {int(o): o.label for o in Outcome} == {0: "running", 1: "landed", 2: "timeout", 3: "diverged",
                                                     4: "glideslope"}


@pytest.mark.parametrize("name", list(experiments.REGISTRY))
def test_reward_terms_sum_to_the_two_streams(name):
    spec = experiments.get(name).sim
    sim = LanderSim(spec, 10, gen(4))
    action = torch.randn(10, 3, generator=gen(5), dtype=F64)
    out = sim.step(action)
    assert torch.equal(out.terms.shaping, out.reward_shaping)
    assert torch.equal(out.terms.terminal, out.reward_terminal)
    assert set(out.terms.as_tensors()) == set(TERM_NAMES)
    assert torch.equal(out.end.terminated, out.terminated) and torch.equal(out.end.truncated, out.truncated)


def test_reward_terms_logged_per_episode_sum_to_the_return():
    exp = experiments.get("exp1")
    df, _ = run_episodes(exp.sim, DrdvController(exp.drdv), 20, seed=3, log_terms=True)
    plain, _ = run_episodes(exp.sim, DrdvController(exp.drdv), 20, seed=3)
    terms = [f"reward_{name}" for name in TERM_NAMES]
    # The log adds columns and changes nothing else.
    assert list(df.drop(columns=terms).columns) == list(plain.columns)
    assert df.drop(columns=terms).equals(plain)
    assert (df["reward_bonus"] == exp.sim.reward.bonus * df["success"]).all()
    assert (df["reward_effort"] < 0).all() and (df["reward_tracking"] <= 0).all()


DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
def test_simulator_and_rollout_run_on_a_device(device):
    from gnc_meta.learning.ppo import PPO, TrainConfig, collect, lander_factory

    exp = experiments.get("exp1")
    sim = LanderSim(exp.sim, 6, gen(7), device=device)
    cpu = LanderSim(exp.sim, 6, gen(7))
    assert sim.rows.state.r.device.type == device
    # The draws come from the CPU generator: the same episodes on every device.
    torch.testing.assert_close(sim.rows.params.r0.cpu(), cpu.rows.params.r0, rtol=0, atol=0)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        ppo = PPO(exp.sim.obs_dim, 3, TrainConfig(unroll_steps=2), device=device)
    rollout, raw = collect(lander_factory(exp.training_sim, device), ppo.policy, ppo.scaler, 4, gen(1), gen(2), 2)
    assert rollout.obs.device.type == device and rollout.stats.r_f.shape == (4,)
    ppo.scaler.update(raw)
    stats = ppo.update(rollout)
    assert math.isfinite(stats.kl) and math.isfinite(stats.value_loss)
