"""The asteroid environment (paper: 'Asteroid Landing Environment', Eq. EQOM2b; REFERENCE:
'Asteroid environment'): accelerations by hand, the target-to-asteroid frame shift, pulsed
thrust, initial-condition and per-episode parameter ranges, and DR/DV with a tuned gravity.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gnc_meta.common import io
from gnc_meta.common.layout import tuning_path
from gnc_meta.evaluation import run_episodes, summarize
from gnc_meta.experiments import ASTEROID, EXP5, REGISTRY
from gnc_meta.guidance.drdv import DrdvController
from gnc_meta.sim import physics
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.spec import SphericalInitialConditions
from gnc_meta.tuning import tune, tuned_config, with_gravity

D = torch.float64
TARGET = torch.tensor([0.0, 0.0, 250.0], dtype=D)
G = 6.674e-11


def t3(*rows):
    return torch.tensor(rows, dtype=D)


def zeros(n=1):
    return torch.zeros(n, 3, dtype=D)


def accel(r, v, gm=0.0, omega=(0.0, 0.0, 0.0), srp=(0.0, 0.0, 0.0), attractive=True):
    r, v = t3(r), t3(v)
    return physics.asteroid_accel(r, v, TARGET, torch.tensor([gm], dtype=D), t3(omega), t3(srp),
                                  attractive)[0]


# ----- asteroid_accel by hand ------------------------------------------------

def test_gravity_on_the_axis_by_hand():
    gm = 13.0
    a = accel((0.0, 0.0, 750.0), (0.0, 0.0, 0.0), gm=gm)  # r_a = (0, 0, 1000)
    torch.testing.assert_close(a, torch.tensor([0.0, 0.0, -gm / 1e6], dtype=D), rtol=1e-12, atol=0.0)


def test_gravity_direction_and_magnitude_off_axis():
    gm = 7.5
    r = (300.0, -400.0, 950.0)
    r_a = np.array(r) + np.array([0.0, 0.0, 250.0])
    a = accel(r, (0.1, 0.2, -0.3), gm=gm).numpy()  # velocity does not matter without rotation
    dist = np.linalg.norm(r_a)
    np.testing.assert_allclose(np.linalg.norm(a), gm / dist**2, rtol=1e-12)
    np.testing.assert_allclose(a / np.linalg.norm(a), -r_a / dist, rtol=1e-12)


def test_repulsive_flips_gravity_only():
    kw = dict(gm=9.0, omega=(1e-3, -2e-3, 3e-3), srp=(1e-6, 2e-6, -3e-6))
    r, v = (50.0, 20.0, 600.0), (0.05, -0.02, -0.1)
    attract = accel(r, v, attractive=True, **kw)
    repel = accel(r, v, attractive=False, **kw)
    gravity = accel(r, v, gm=9.0)  # gravity alone (attractive)
    torch.testing.assert_close(attract - repel, 2 * gravity, rtol=1e-12, atol=1e-18)
    no_gravity = accel(r, v, omega=kw["omega"], srp=kw["srp"])
    torch.testing.assert_close(attract, no_gravity + gravity, rtol=1e-12, atol=1e-18)
    torch.testing.assert_close(repel, no_gravity - gravity, rtol=1e-12, atol=1e-18)


def test_coriolis_by_hand():
    w, vx = 1e-3, 0.07
    # r on the rotation axis (x_a = y_a = 0): no centrifugal term; gm = 0: no gravity.
    a = accel((0.0, 0.0, 400.0), (vx, 0.0, 0.0), omega=(0.0, 0.0, w))
    # 2 v x w = 2 (vx, 0, 0) x (0, 0, w) = (0, -2 vx w, 0)
    torch.testing.assert_close(a, torch.tensor([0.0, -2 * vx * w, 0.0], dtype=D), rtol=1e-12, atol=1e-20)


def test_centrifugal_by_hand():
    w = 2e-3
    r = (120.0, -80.0, 400.0)
    x_a, y_a = 120.0, -80.0
    a = accel(r, (0.0, 0.0, 0.0), omega=(0.0, 0.0, w))
    # (w x r_a) x w = w^2 (x_a, y_a, 0) for w along z
    torch.testing.assert_close(a, torch.tensor([w * w * x_a, w * w * y_a, 0.0], dtype=D), rtol=1e-12, atol=1e-20)


def test_coriolis_and_centrifugal_combined():
    w, vx = 1e-3, 0.07
    r = (120.0, -80.0, 400.0)
    a = accel(r, (vx, 0.0, 0.0), omega=(0.0, 0.0, w))
    expected = torch.tensor([w * w * 120.0, -2 * vx * w + w * w * -80.0, 0.0], dtype=D)
    torch.testing.assert_close(a, expected, rtol=1e-12, atol=1e-20)


def test_general_rotation_matches_vector_identity():
    """(w x r_a) x w = |w|^2 r_a - (w . r_a) w, and 2 v x w, for a rotation not along an axis."""
    omega = np.array([3e-4, -7e-4, 5e-4])
    r, v = np.array([40.0, 10.0, 300.0]), np.array([0.02, -0.05, -0.08])
    r_a = r + np.array([0.0, 0.0, 250.0])
    expected = 2 * np.cross(v, omega) + omega.dot(omega) * r_a - omega.dot(r_a) * omega
    np.testing.assert_allclose(accel(tuple(r), tuple(v), omega=tuple(omega)).numpy(), expected,
                               rtol=1e-10, atol=1e-20)


def test_srp_adds_a_constant():
    srp = (1e-6, -5e-7, 2.5e-7)
    kw = dict(gm=11.0, omega=(0.0, 0.0, 1e-3))
    r, v = (10.0, 30.0, 700.0), (0.01, 0.02, -0.05)
    with_srp = accel(r, v, srp=srp, **kw)
    without = accel(r, v, **kw)
    torch.testing.assert_close(with_srp - without, t3(srp)[0], rtol=1e-9, atol=1e-18)
    torch.testing.assert_close(accel(r, v, srp=srp), t3(srp)[0], rtol=0, atol=0)  # srp alone


def test_batched_rows_are_independent():
    r = t3((0.0, 0.0, 750.0), (100.0, 0.0, 0.0))
    v = zeros(2)
    gm = torch.tensor([1.0, 2.0], dtype=D)
    a = physics.asteroid_accel(r, v, TARGET, gm, zeros(2), zeros(2))
    torch.testing.assert_close(a[0], torch.tensor([0.0, 0.0, -1e-6], dtype=D))
    r_a = torch.tensor([100.0, 0.0, 250.0], dtype=D)
    torch.testing.assert_close(a[1], -2.0 * r_a / r_a.norm() ** 3)


# ----- the frame shift in the simulator --------------------------------------

def test_target_is_250_m_from_the_centre():
    sim = LanderSim(ASTEROID.sim, 4, torch.Generator().manual_seed(0))
    torch.testing.assert_close(sim.target, TARGET)
    gm = torch.full((1,), 5.0, dtype=D)
    a = physics.asteroid_accel(zeros(), zeros(), sim.target, gm, zeros(), zeros())[0]
    # At the target (r = 0): |r_a| = 250 m, gravity straight down (towards the centre).
    torch.testing.assert_close(a, torch.tensor([0.0, 0.0, -5.0 / 250.0**2], dtype=D))


@pytest.mark.parametrize("experiment", ["asteroid", "exp5"])
def test_simulator_integrates_with_r_a_equal_r_plus_target(experiment):
    spec = REGISTRY[experiment].sim
    sim = LanderSim(spec, 16, torch.Generator().manual_seed(3))
    rows = sim.rows
    action = torch.rand(16, 3, generator=torch.Generator().manual_seed(4), dtype=D) * 2 - 1
    thrust = sim.thrust(action)
    mdot = physics.mass_flow(thrust, spec.vehicle.isp_s, spec.vehicle.g_ref_mps2)
    got = sim._integrate(rows.state.r, rows.state.v, rows.state.m, thrust, mdot)

    origin = torch.zeros(3, dtype=D)

    def accel_fn(ri, vi):  # the asteroid-centred position computed here, not by the simulator
        gm = G * rows.params.asteroid_mass_kg
        return physics.asteroid_accel(ri + TARGET, vi, origin, gm, rows.params.omega, rows.params.env_accel)

    want = physics.rk4_step(rows.state.r, rows.state.v, rows.state.m, thrust, mdot, accel_fn, spec.integration.dt_s,
                            spec.vehicle.dry_mass_kg)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-12, atol=1e-12)

    # And one navigation step is three RK4 steps of 2 s with the thrust held.
    r, v, m = rows.state.r.clone(), rows.state.v.clone(), rows.state.m.clone()
    out = sim.step(action)
    for _ in range(3):
        r, v, m = physics.rk4_step(r, v, m, thrust, mdot, accel_fn, 2.0, spec.vehicle.dry_mass_kg)
    torch.testing.assert_close(sim.rows.state.r, r, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(sim.rows.state.v, v, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(sim.rows.state.t, torch.full((16,), 6.0, dtype=D))
    torch.testing.assert_close(out.thrust, thrust)


def test_free_drift_under_gravity_falls_towards_the_centre():
    """No thrust, ideal asteroid: the lander accelerates along -r_a."""
    sim = LanderSim(ASTEROID.sim, 8, torch.Generator().manual_seed(1))
    r_a0 = sim.rows.state.r + TARGET
    v0 = sim.rows.state.v.clone()
    sim.step(torch.zeros(8, 3, dtype=D))
    dv = sim.rows.state.v - v0
    cos = (dv * -r_a0).sum(-1) / (dv.norm(dim=-1) * r_a0.norm(dim=-1))
    assert bool((cos > 0.999).all()), cos


# ----- pulsed thrust ---------------------------------------------------------

def test_pulsed_thrust_bins():
    values = torch.tensor([-2.0, -0.5, -0.3, 0.0, 0.3, 0.34, 5.0], dtype=D)
    expected = torch.tensor([-2.0, -2.0, 0.0, 0.0, 0.0, 2.0, 2.0], dtype=D)
    action = values.unsqueeze(-1).expand(-1, 3).clone()
    got = physics.pulsed_thrust(action, 2.0, 1.0 / 3.0)
    torch.testing.assert_close(got, expected.unsqueeze(-1).expand(-1, 3))
    # per axis, independently
    mixed = physics.pulsed_thrust(torch.tensor([[-0.5, 0.0, 0.34]], dtype=D), 2.0, 1.0 / 3.0)
    torch.testing.assert_close(mixed, torch.tensor([[-2.0, 0.0, 2.0]], dtype=D))


def test_simulator_thrust_is_pulsed():
    sim = LanderSim(EXP5.sim, 200, torch.Generator().manual_seed(0))
    action = torch.randn(200, 3, generator=torch.Generator().manual_seed(1), dtype=D) * 2
    thrust = sim.thrust(action)
    assert set(thrust.unique().tolist()) == {-2.0, 0.0, 2.0}
    assert float(thrust.norm(dim=-1).max()) <= math.sqrt(12) + 1e-12  # |T| up to 3.46 N
    assert EXP5.sim.pulsed.threshold == pytest.approx(1 / 3)


# ----- initial conditions ----------------------------------------------------

@pytest.fixture(scope="module")
def ics():
    r, v, m = SphericalInitialConditions().sample(20_000, torch.Generator().manual_seed(0))
    return r.numpy(), v.numpy(), m.numpy()


def test_initial_distance_and_angles(ics):
    r, _, _ = ics
    d = np.linalg.norm(r, axis=1)
    assert d.min() >= 900 and d.max() <= 1100
    polar = np.degrees(np.arccos(r[:, 2] / d))
    assert polar.min() >= 0 and polar.max() <= 45 + 1e-9
    azimuth = np.degrees(np.arctan2(r[:, 1], r[:, 0]))
    assert azimuth.min() >= -180 and azimuth.max() <= 180
    # every quadrant of azimuth is used
    assert np.histogram(azimuth, bins=4, range=(-180, 180))[0].min() > 4000
    # polar angle uniform in [0, 45] deg: both halves (and the edges) are populated
    low_half = np.mean(polar < 22.5)
    assert 0.45 < low_half < 0.55
    assert polar.max() > 44 and polar.min() < 1
    assert 900 < d.min() < 905 and 1095 < d.max() < 1100


def test_initial_speed_heading_and_mass(ics):
    r, v, m = ics
    speed = np.linalg.norm(v, axis=1)
    assert speed.min() >= 0.05 and speed.max() <= 0.10
    los = -r / np.linalg.norm(r, axis=1, keepdims=True)
    heading = np.degrees(np.arccos(np.clip((v * los).sum(1) / speed, -1, 1)))
    assert heading.max() <= 45 + 1e-6
    assert heading.max() > 40  # values near 45 deg occur
    assert heading.min() < 5
    assert m.min() >= 450 and m.max() <= 500
    assert m.mean() == pytest.approx(475, abs=1)


# ----- per-episode parameters ------------------------------------------------

def test_exp5_per_episode_parameters():
    rows = LanderSim(EXP5.sim, 5000, torch.Generator().manual_seed(2)).rows
    omega, mass, srp = rows.params.omega.numpy(), rows.params.asteroid_mass_kg.numpy(), rows.params.env_accel.numpy()
    assert np.abs(omega).max() <= 1e-3 and np.abs(omega).max() > 0.99e-3
    assert mass.min() >= 2e10 * (1 - 1e-12) and mass.max() <= 2e11 * (1 + 1e-12)
    assert mass.min() < 2.2e10 and mass.max() > 1.95e11
    assert np.abs(srp).max() <= 1e-6 and np.abs(srp).max() > 0.99e-6
    # independent per axis and per episode
    assert len(np.unique(omega[:, 0])) == 5000
    assert abs(np.corrcoef(omega[:, 0], omega[:, 1])[0, 1]) < 0.05


def test_asteroid_ideal_has_no_rotation_or_srp():
    rows = LanderSim(ASTEROID.sim, 500, torch.Generator().manual_seed(2)).rows
    assert bool((rows.params.omega == 0).all())
    assert bool((rows.params.env_accel == 0).all())
    mass = rows.params.asteroid_mass_kg.numpy()
    assert mass.min() >= 2e10 * (1 - 1e-12) and mass.max() <= 2e11 * (1 + 1e-12)


@pytest.mark.parametrize("name,dim", [("asteroid", 4), ("exp5", 4), ("mars", 5), ("exp1", 5)])
def test_observation_dimension(name, dim):
    spec = REGISTRY[name].sim
    sim = LanderSim(spec, 3, torch.Generator().manual_seed(0))
    obs = sim.observe()
    assert spec.obs_dim == dim == sim.obs_dim
    assert obs.vector.shape == (3, dim)


def test_asteroid_observation_is_velocity_error_and_t_go():
    """[v - v_targ, t_go] with v_targ = -v0 r/|r| (1 - exp(-t_go / tau1)), t_go = |r| / |v|."""
    sim = LanderSim(EXP5.sim, 5, torch.Generator().manual_seed(0))
    r, v = sim.rows.state.r, sim.rows.state.v
    t_go = r.norm(dim=-1) / v.norm(dim=-1)
    v_targ = -0.5 * r / r.norm(dim=-1, keepdim=True) * (1 - torch.exp(-t_go / 250.0)).unsqueeze(-1)
    expected = torch.cat([v - v_targ, t_go.unsqueeze(-1)], -1)
    torch.testing.assert_close(sim.observe().vector, expected)


# ----- DR/DV with a tuned nominal gravity -----------------------------------

def _drdv_summary(g, episodes=300):
    df, _ = run_episodes(ASTEROID.sim, DrdvController(with_gravity(ASTEROID.drdv, g)), episodes, 0)
    return summarize(df)


def test_tuned_drdv_lands_in_the_ideal_case():
    s = _drdv_summary(0.005)
    assert s["position_m"]["mean"] < 1.0, s["position_m"]
    assert s["velocity_mps"]["mean"] < 0.2, s["velocity_mps"]
    assert s["success_rate"] >= 0.95, s


def test_untuned_gravity_does_much_worse():
    s = _drdv_summary(0.001, episodes=100)
    assert s["position_m"]["mean"] > 10.0, s["position_m"]
    assert s["success_rate"] < 0.5


def test_drdv_asteroid_thrust_is_pulsed_and_has_no_gravity_term():
    cfg = with_gravity(ASTEROID.drdv, 0.005)
    assert cfg.gravity_mps2 == (0.0, 0.0, -0.005)
    assert cfg.gravity_in_command is False and cfg.thrust_max_n == 2.0
    ctrl = DrdvController(cfg)
    r, v = t3((10.0, -20.0, 300.0)), t3((0.01, 0.02, -0.1))
    a = ctrl.acceleration(r, v)
    from gnc_meta.guidance.drdv import time_to_go

    t_go = time_to_go(r, v, ctrl.g, cfg.t_go_min_s).unsqueeze(-1)
    torch.testing.assert_close(a, -6 * r / t_go**2 - 4 * v / t_go)


def test_tune_returns_the_best_trial():
    record = tune(ASTEROID, episodes=60, points=5, refine_points=3)
    best = record["best_gravity_mps2"]
    assert 1e-4 <= best <= 0.1
    scores = [t["score"] for t in record["trials"]]
    assert record["best"]["score"] == min(scores)
    assert record["best"]["gravity_mps2"] == best
    assert len(record["trials"]) >= 5
    # the best tuned value is far better than the default-ish low gravity
    low = min(record["trials"], key=lambda t: t["gravity_mps2"])
    assert record["best"]["score"] < low["score"]


def test_tune_refuses_a_spec_without_drdv():
    from dataclasses import replace

    with pytest.raises(ValueError):
        tune(replace(ASTEROID, drdv=None), episodes=5, points=3, refine_points=3)


def test_tuned_config_reads_the_saved_value(tmp_path):
    assert tuned_config(ASTEROID, tmp_path) == ASTEROID.drdv  # nothing saved: the default
    path = tmp_path / "asteroid" / "drdv" / "tuning.json"
    assert tuning_path(tmp_path, "asteroid") == path
    io.write_json(path, {"experiment": "asteroid", "best_gravity_mps2": 0.0042})
    cfg = tuned_config(ASTEROID, tmp_path)
    assert cfg.gravity_mps2 == (0.0, 0.0, -0.0042)
    assert cfg.thrust_max_n == ASTEROID.drdv.thrust_max_n
    assert cfg.gravity_in_command == ASTEROID.drdv.gravity_in_command
    # another experiment's directory is not read
    assert tuned_config(EXP5, tmp_path) == EXP5.drdv
