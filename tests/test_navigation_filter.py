"""The drdv-pf row's particle filter (gnc_meta.guidance.particle_filter) and its controller."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch
from cli_helpers import assert_ok, assert_user_error, invoke

from gnc_meta import evaluation, experiments
from gnc_meta.controllers import PolicyNotAvailable, drdv_pf_controller, load_controller
from gnc_meta.guidance.catalog import parse_policy, sort_key
from gnc_meta.guidance.filter_config import DEFAULT_PARTICLES, BadParticleCount, FilterConfig, check_particles
from gnc_meta.guidance.particle_filter import (ParticleFilter, Particles, effective_sample_size,
                                               systematic_indices)
from gnc_meta.sim.sensors import NADIR, RADAR_FOUR, AltimeterSpec, altimeter_readings, beam_directions
from gnc_meta.sim.spec import LanderSpec
from gnc_meta.sim.surfaces import FlatPlane

# Four radar beams pointed straight down over the plane z = 0: the ranges give the altitude
# (range cos 22.5 deg = z) and the Doppler readings the velocity, with a known answer.
FLAT = LanderSpec(observation=AltimeterSpec(beams=RADAR_FOUR, pointing=NADIR, surface=FlatPlane()))


def fly_over_flat_plane(pf: ParticleFilter, r: torch.Tensor, v: torch.Tensor, prior_r: torch.Tensor,
                        prior_v: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The filter `pf` over `steps` navigation steps of descents from r, v (n, 3) over the flat
    plane, its prior about prior_r, prior_v, the truth flown noise-free at about hover thrust
    (~ -1 m/s^2 net). Returns |altitude error| [m] and |velocity error| [m/s] (steps, n)."""
    n = r.shape[0]
    exact = ParticleFilter(FLAT, FilterConfig(particles=1, process_accel_mps2=0.0))  # the truth's dynamics
    m = torch.full((n,), 2000.0, dtype=torch.float64)
    truth = Particles(r[:, None], v[:, None], torch.zeros(n, 1, dtype=torch.float64), m)
    belief = pf.initial(prior_r, prior_v, m)
    thrust = torch.tensor([[0.0, 0.0, 9000.0]] * n, dtype=torch.float64)
    directions = beam_directions(FLAT.observation, r, v)
    dz, dv = [], []
    for step in range(steps):
        if step:
            belief, truth = pf.propagate(belief, thrust), exact.propagate(truth, thrust)
        readings = altimeter_readings(FLAT.observation, FlatPlane(), truth.r[:, 0], truth.v[:, 0])
        belief = pf.update(belief, readings, directions)
        r_hat, v_hat = pf.estimate(belief)
        belief = pf.resample(belief)
        dz.append((r_hat[:, 2] - truth.r[:, 0, 2]).abs())
        dv.append((v_hat - truth.v[:, 0]).norm(dim=-1))
    return torch.stack(dz), torch.stack(dv)


def test_filter_recovers_altitude_and_velocity_over_a_flat_plane():
    n = 8
    r = torch.tensor([[100.0 * i, 0.0, 2000.0 + 20 * i] for i in range(n)], dtype=torch.float64)
    v = torch.tensor([[-20.0, 5.0, -60.0]] * n, dtype=torch.float64)
    # The prior is off by 2 sigma in altitude and vertical speed: the readings must correct it.
    dz, dv = fly_over_flat_plane(ParticleFilter(FLAT, FilterConfig(particles=128, seed=1)), r, v,
                                 r + torch.tensor([0.0, 0.0, 200.0]), v + torch.tensor([0.0, 0.0, 2.0]), 60)
    # Prior errors 200 m and 2 m/s; the horizontal position is unobservable over a plane.
    assert float(dz[-1].max()) < 10.0
    assert float(dv[-1].max()) < 0.5


@pytest.mark.parametrize("seed", [0, 1])
def test_estimate_error_shrinks_as_the_particle_count_grows(seed):
    """16 against 128 particles on the same 64 flat-plane descents (seeded starts 1.5 to 2.5 km
    up, the prior about the true state with the filter's own sigmas, its seed fixed), mean
    errors over 40 steps: measured about 10 m / 0.32 m/s against 1.8 m / 0.10 m/s for seeds 0
    to 2, so halving leaves a margin of more than 2 on what 8x the particles gives."""
    n = 64
    uniform = torch.rand(n, 2, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    r = torch.stack([1000.0 * uniform[:, 0], torch.zeros(n, dtype=torch.float64), 1500.0 + 1000.0 * uniform[:, 1]], -1)
    v = torch.tensor([[-20.0, 5.0, -60.0]] * n, dtype=torch.float64)
    errors = [fly_over_flat_plane(ParticleFilter(FLAT, FilterConfig(particles=p, seed=seed)), r, v, r, v, 40)
              for p in (16, 128)]
    (z16, v16), (z128, v128) = ((float(dz.mean()), float(dv.mean())) for dz, dv in errors)
    assert z128 < 0.5 * z16 and v128 < 0.5 * v16


def test_drdv_pf_lands_the_first_exp6_test_episodes(tmp_path):
    """Six exp6 test episodes flown on the filter's estimate (64 particles, the default) all
    touch down, each within 10 m of the target and at under 1 m/s: on 200 episodes the row missed
    by 1.4 m on the mean and 11 m at most with a 1.7 m mean estimate error at the end
    (docs/findings.md), and 10 m is about the paper's best exp6 mean miss (GRU-60, 7.9 m),
    so a larger miss here means the filter has lost the lander, not bad luck. DR/DV flies
    the authors' nominal gravity (0.01 m/s^2: tmp_path has no exp5 tuning), which touches down
    at 0.43 m/s on the mean with the true state (50 episodes; 0.02 tuned), and 0.3 to 0.6 m/s
    here: 1 m/s leaves the estimate error a margin without letting a crash through."""
    spec = experiments.get_variant("exp6")
    df, _ = evaluation.run_episodes(spec.sim, drdv_pf_controller(spec, tmp_path), 6, 0)
    assert (df["outcome"] == "landed").all()
    assert df["r_f_norm_m"].max() < 10.0 and df["v_f_norm_mps"].max() < 1.0


def test_systematic_resampling_draws_each_particle_floor_or_ceil_of_p_w():
    generator = torch.Generator().manual_seed(3)
    weights = torch.rand(50, 16, generator=generator, dtype=torch.float64) ** 4
    weights = weights / weights.sum(-1, keepdim=True)
    u0 = torch.rand(50, 1, generator=generator, dtype=torch.float64)
    index = systematic_indices(weights, u0)
    counts = torch.zeros_like(weights).scatter_add_(1, index, torch.ones_like(weights))
    expected = 16 * weights
    assert bool(((counts >= expected.floor() - 1e-9) & (counts <= expected.ceil() + 1e-9)).all())
    assert bool((index.diff(dim=-1) >= 0).all())  # evenly spaced pointers: sorted indices


def test_resampling_keeps_weights_normalised_and_resets_degenerate_rows():
    pf = ParticleFilter(FLAT, FilterConfig(particles=32))
    n = 4
    r = torch.zeros(n, 3, dtype=torch.float64) + torch.tensor([0.0, 0.0, 1000.0])
    belief = pf.initial(r, torch.zeros(n, 3, dtype=torch.float64), torch.full((n,), 2000.0, dtype=torch.float64))
    log_w = belief.log_w.clone()
    log_w[:2, 0] = 50.0  # rows 0, 1 degenerate (ESS ~ 1); rows 2, 3 uniform (ESS = P)
    log_w = log_w - torch.logsumexp(log_w, -1, keepdim=True)
    after = pf.resample(replace(belief, log_w=log_w))
    assert torch.allclose(torch.logsumexp(after.log_w, -1), torch.zeros(n, dtype=torch.float64))
    assert torch.allclose(effective_sample_size(after.weights), torch.full((n,), 32.0, dtype=torch.float64))
    assert torch.equal(after.r[2:], belief.r[2:])  # not resampled: unchanged
    # The degenerate rows are copies of their one heavy particle (plus the roughening jitter).
    assert float((after.r[:2] - belief.r[:2, :1]).abs().max()) < float((belief.r[:2] - belief.r[:2, :1]).abs().max())


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "64"])
def test_bad_particle_counts_are_refused_in_one_line(bad):
    with pytest.raises(BadParticleCount) as info:
        check_particles(bad)
    assert "\n" not in str(info.value)
    with pytest.raises(BadParticleCount):
        FilterConfig(particles=bad)


def test_a_particle_count_too_large_for_memory_is_refused():
    with pytest.raises(BadParticleCount, match="at most"):
        check_particles(1_000, episodes=10_000)


def test_drdv_pf_is_a_policy_of_the_sensor_experiments_only(tmp_path):
    pid = parse_policy("drdv-pf")
    assert pid.name == "drdv-pf" and not pid.learned
    with pytest.raises(PolicyNotAvailable, match="altimeter"):
        load_controller(experiments.get_variant("exp1"), pid, tmp_path)


def test_a_particle_count_names_its_own_row():
    pid = parse_policy("drdv-pf256")
    assert pid.name == "drdv-pf256" and pid.particles == 256 and "256" in pid.label
    assert parse_policy(f"drdv-pf{DEFAULT_PARTICLES}") == parse_policy("drdv-pf")  # one name for the default row
    names = ["drdv-pf256", "drdv-pf", "drdv-pf16", "mlp"]
    assert sorted(names, key=sort_key) == ["drdv-pf16", "drdv-pf", "drdv-pf256", "mlp"]
    with pytest.raises(BadParticleCount):
        parse_policy("drdv-pf0")


@pytest.mark.parametrize("row, needle", [("drdv-pf0", "positive integer"), ("drdv-pf-5", "positive integer"),
                                         ("drdv-pf1000", "at most")])
def test_evaluate_refuses_a_bad_particle_count_before_any_work(tmp_path, row, needle):
    assert_user_error(invoke("evaluate", "exp6", "-p", row, "--results-dir", tmp_path), needle)
    assert not any(tmp_path.iterdir())  # nothing made


def test_evaluate_with_a_particle_count_writes_its_own_row(tmp_path):
    assert_ok(invoke("evaluate", "exp6", "-p", "drdv-pf8", "-n", 4, "--results-dir", tmp_path))
    manifest = json.loads((tmp_path / "exp6" / "drdv-pf8" / "manifest.json").read_text())
    assert manifest["policy"] == "drdv-pf8" and manifest["controller"]["filter"]["particles"] == 8
    assert not (tmp_path / "exp6" / "drdv-pf").exists()


def test_drdv_pf_evaluation_writes_navigation_columns(tmp_path):
    spec = experiments.get_variant("exp3")
    result = evaluation.evaluate(spec.sim, drdv_pf_controller(spec, tmp_path, 16), 20, 0)
    for name in evaluation.NAVIGATION_COLUMNS:
        assert result.episodes[name].notna().all()
        assert set(result.summary["navigation"][name]) == {"mean", "sigma", "max", "min"}
    assert result.summary["navigation"]["nav_velocity_error_rms_mps"]["mean"] < 5.0
    assert (result.episodes["outcome"] != "diverged").all()
