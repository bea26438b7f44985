"""Physics, thrust model, shaping field, rewards and termination of the Mars lander.

Analytic checks (free fall, constant thrust with linear mass flow) use tight
tolerances; every expected value is computed here independently of gnc_meta.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gnc_meta.sim import physics
from gnc_meta.sim.lander import DIVERGED, LANDED, RUNNING, TIMEOUT, LanderSim
from gnc_meta.sim.shaping import target_velocity
from gnc_meta.sim.spec import (EngineFailure, EstimateBias, LanderSpec, RewardSpec, ShapingField, VehicleSpec,
                               box)

F64 = torch.float64
G_MARS = (0.0, 0.0, -3.7114)
ISP, G_REF = 225.0, 9.8
DRY = 200.0


def t64(x):
    return torch.tensor(x, dtype=F64)


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def integrate(step_fn, r, v, m, thrust, mdot, accel, dt, n):
    """n steps of one of the two RK4 functions; accel is a tensor (N, 3)."""
    for _ in range(n):
        if step_fn is physics.rk4_step:
            r, v, m = physics.rk4_step(r, v, m, thrust, mdot, lambda ri, vi: accel, dt, DRY)
        else:
            r, v, m = physics.rk4_step_constant_accel(r, v, m, thrust, mdot, accel, dt, DRY)
    return r, v, m


BOTH_RK4 = pytest.mark.parametrize("step_fn", [physics.rk4_step, physics.rk4_step_constant_accel],
                                   ids=["rk4_step", "rk4_step_constant_accel"])


# ----------------------------------------------------------------- free fall
@BOTH_RK4
def test_free_fall_matches_parabola(step_fn):
    r0 = t64([[100.0, -50.0, 2300.0], [0.0, 0.0, 10.0]])
    v0 = t64([[-30.0, 10.0, -80.0], [1.0, 2.0, 3.0]])
    m0 = t64([2000.0, 1500.0])
    g = t64([G_MARS, (0.1, -0.2, -3.5)])
    zero_t = torch.zeros(2, 3, dtype=F64)
    dt, n = 0.05, 100
    r, v, m = integrate(step_fn, r0, v0, m0, zero_t, torch.zeros(2, dtype=F64), g, dt, n)
    t = dt * n
    r_exact = r0.numpy() + v0.numpy() * t + 0.5 * g.numpy() * t * t
    v_exact = v0.numpy() + g.numpy() * t
    np.testing.assert_allclose(r.numpy(), r_exact, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v.numpy(), v_exact, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(m.numpy(), m0.numpy())


# ---------------------------------------------- constant thrust, mass flow
def tsiolkovsky(r0, v0, m0, T, g, t):
    """Closed form for constant thrust vector T, m(t) = m0 - k t, k = |T| / (Isp g_ref).

    v(t) = v0 + g t - (T/k) ln(1 - k t / m0)
    r(t) = r0 + v0 t + g t^2/2 + (T/k) [((m0 - k t)/k) ln(1 - k t/m0) + t]
    (the second is the integral of the first: d/dt of the bracket is
    -ln(1 - k t/m0) - 1 + 1)."""
    k = np.linalg.norm(T) / (ISP * G_REF)
    log_u = math.log1p(-k * t / m0)
    v = v0 + g * t - (T / k) * log_u
    r = r0 + v0 * t + 0.5 * g * t * t + (T / k) * (((m0 - k * t) / k) * log_u + t)
    return r, v, m0 - k * t


def test_tsiolkovsky_position_is_integral_of_velocity():
    # Independent check of the position formula: differentiate it numerically.
    r0, v0, g = np.zeros(3), np.array([1.0, -2.0, -50.0]), np.array(G_MARS)
    T, m0, t, h = np.array([3000.0, -2000.0, 12000.0]), 1900.0, 3.0, 1e-4
    rp, _, _ = tsiolkovsky(r0, v0, m0, T, g, t + h)
    rm, _, _ = tsiolkovsky(r0, v0, m0, T, g, t - h)
    _, v, _ = tsiolkovsky(r0, v0, m0, T, g, t)
    np.testing.assert_allclose((rp - rm) / (2 * h), v, rtol=1e-9)


@BOTH_RK4
def test_constant_thrust_matches_closed_form(step_fn):
    r0 = t64([[500.0, -300.0, 2350.0], [0.0, 0.0, 1000.0]])
    v0 = t64([[-40.0, 20.0, -80.0], [0.0, 0.0, 0.0]])
    m0 = t64([2100.0, 1800.0])
    T = t64([[3000.0, -2000.0, 14000.0], [0.0, 0.0, 2000.0]])
    g = t64([G_MARS, G_MARS])
    mdot = physics.mass_flow(T, ISP, G_REF)
    np.testing.assert_allclose(mdot.numpy(), -T.norm(dim=-1).numpy() / (ISP * G_REF), rtol=1e-15)
    dt, n = 0.05, 80  # 4 s
    r, v, m = integrate(step_fn, r0, v0, m0, T, mdot, g, dt, n)
    for i in range(2):
        r_e, v_e, m_e = tsiolkovsky(r0[i].numpy(), v0[i].numpy(), float(m0[i]), T[i].numpy(),
                                    g[i].numpy(), dt * n)
        dr = np.linalg.norm(r_e - r0[i].numpy())
        dv = np.linalg.norm(v_e - v0[i].numpy())
        assert np.linalg.norm(r[i].numpy() - r_e) <= 1e-8 * dr, (r[i], r_e)
        assert np.linalg.norm(v[i].numpy() - v_e) <= 1e-8 * dv, (v[i], v_e)
        assert abs(float(m[i]) - m_e) <= 1e-9 * m_e


def test_rk4_variants_agree():
    g = torch.Generator().manual_seed(3)
    n = 64
    r = torch.rand(n, 3, generator=g, dtype=F64) * 2000
    v = (torch.rand(n, 3, generator=g, dtype=F64) - 0.5) * 160
    m = 1800 + 400 * torch.rand(n, generator=g, dtype=F64)
    T = physics.clip_norm((torch.rand(n, 3, generator=g, dtype=F64) - 0.5) * 30000, 2000.0, 15000.0)
    accel = torch.tensor(G_MARS, dtype=F64) + (torch.rand(n, 3, generator=g, dtype=F64) - 0.5) * 0.4
    mdot = physics.mass_flow(T, ISP, G_REF)
    for dt in (0.05, 0.2, 1.0):
        ra, va, ma = physics.rk4_step(r, v, m, T, mdot, lambda ri, vi: accel, dt, DRY)
        rb, vb, mb = physics.rk4_step_constant_accel(r, v, m, T, mdot, accel, dt, DRY)
        torch.testing.assert_close(ra, rb, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(va, vb, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(ma, mb, rtol=0, atol=0)


@BOTH_RK4
def test_mass_floored_at_dry_mass(step_fn):
    T = t64([[0.0, 0.0, 15000.0]])
    mdot = t64([-100.0])  # would empty the tank well below dry mass
    accel = t64([G_MARS])
    r0, v0 = t64([[0.0, 0.0, 1000.0]]), t64([[0.0, 0.0, -10.0]])
    # Start 1 kg above dry mass: the end of the step is floored.
    _, _, m = integrate(step_fn, r0, v0, t64([DRY + 1.0]), T, mdot, accel, 0.05, 1)
    assert float(m) == DRY
    # At the dry mass the vehicle keeps its mass and the thrust acceleration is T / m_dry.
    r, v, m = integrate(step_fn, r0, v0, t64([DRY]), T, mdot, accel, 0.05, 20)
    assert float(m) == DRY
    t = 1.0
    a = accel[0].numpy() + T[0].numpy() / DRY
    np.testing.assert_allclose(v[0].numpy(), v0[0].numpy() + a * t, atol=1e-10)
    np.testing.assert_allclose(r[0].numpy(), r0[0].numpy() + v0[0].numpy() * t + 0.5 * a * t * t, atol=1e-9)


def test_mass_floor_in_simulator():
    spec = replace(LanderSpec(), vehicle=VehicleSpec(isp_s=1.0))  # absurdly high mass flow
    sim = one_row_sim(spec, r=(0, 0, 2000), v=(0, 0, -10), m=DRY + 5.0)
    sim.step(t64([[0.0, 0.0, 1.0]]))
    assert float(sim.rows.state.m[0]) == DRY


# ------------------------------------------------------------------ thrust
def test_clip_norm_examples():
    T = t64([[30000.0, 0.0, 40000.0],  # norm 50000 -> 15000
             [300.0, 0.0, 400.0],      # norm 500 -> 2000
             [3000.0, -6000.0, 6000.0],  # norm 9000, unchanged
             [0.0, 0.0, 0.0]])         # no direction -> T_min straight up
    out = physics.clip_norm(T, 2000.0, 15000.0)
    expected = t64([[9000.0, 0.0, 12000.0],
                    [1200.0, 0.0, 1600.0],
                    [3000.0, -6000.0, 6000.0],
                    [0.0, 0.0, 2000.0]])
    torch.testing.assert_close(out, expected, rtol=1e-14, atol=1e-10)


def test_mars_thrust_zero_command_is_tmin_up():
    out = physics.mars_thrust(torch.zeros(2, 3, dtype=F64), torch.ones(2, 3, dtype=F64), 2000.0, 15000.0)
    torch.testing.assert_close(out, t64([[0, 0, 2000.0], [0, 0, 2000.0]]), rtol=0, atol=0)


# Components are 0 or of magnitude 1e-6 .. 1e6. (Far smaller magnitudes are outside
# this test: below ~1e-154 the squared norm underflows, so |T| and the direction
# lose precision; below ~1e-162 the norm is 0 and the command is read as zero.)
_magnitude = st.floats(min_value=1e-6, max_value=1e6)
finite = st.one_of(st.just(0.0), _magnitude, _magnitude.map(lambda x: -x))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=8),
       st.floats(min_value=1.0, max_value=5000.0), st.floats(min_value=1.0, max_value=3.0))
def test_clip_norm_property(rows, low, ratio):
    high = low * ratio
    T = t64(rows)
    out = physics.clip_norm(T, low, high)
    norm_in = T.norm(dim=-1)
    norm_out = out.norm(dim=-1)
    assert bool(((norm_out >= low * (1 - 1e-12)) & (norm_out <= high * (1 + 1e-12))).all()), norm_out
    # Inside the range the command is returned as is.
    inside = (norm_in >= low) & (norm_in <= high)
    torch.testing.assert_close(out[inside], T[inside], rtol=1e-13, atol=0)
    # Direction is kept (cosine 1) wherever the command has one.
    has_dir = norm_in > 0
    cos = (out[has_dir] * T[has_dir]).sum(-1) / (norm_out[has_dir] * norm_in[has_dir])
    torch.testing.assert_close(cos, torch.ones_like(cos), rtol=0, atol=1e-12)
    # No direction: T_min straight up.
    zero = norm_in == 0
    if bool(zero.any()):
        expected = torch.zeros_like(out[zero])
        expected[:, 2] = low
        torch.testing.assert_close(out[zero], expected, rtol=0, atol=0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=8))
def test_mars_thrust_property(rows):
    """mars_thrust(a) = clip_norm(a * T_max): |T| in [T_min, T_max], along a."""
    a = t64(rows) / 1e5
    out = physics.mars_thrust(a, torch.ones_like(a), 2000.0, 15000.0)
    torch.testing.assert_close(out, physics.clip_norm(a * 15000.0, 2000.0, 15000.0), rtol=1e-15, atol=0)
    n = out.norm(dim=-1)
    assert bool(((n >= 2000.0 - 1e-9) & (n <= 15000.0 + 1e-9)).all())


# ------------------------------------------------------------ engine failure
def failure_spec(p, lateral=2.5, vertical=1.5):
    return replace(LanderSpec(), vehicle=VehicleSpec(thrust_max_n=24000.0),
                   engine_failure=EngineFailure(probability=p, lateral_factor=lateral, vertical_factor=vertical))


def test_engine_failure_always():
    n = 4000
    sim = LanderSim(failure_spec(1.0), n, gen(11))
    s = sim.rows.params.thrust_scale.numpy()
    assert s.shape == (n, 3)
    np.testing.assert_allclose(s[:, 2], 1 / 1.5, rtol=0, atol=1e-15)
    x_failed = np.isclose(s[:, 0], 1 / 2.5, rtol=0, atol=1e-15) & (s[:, 1] == 1.0)
    y_failed = np.isclose(s[:, 1], 1 / 2.5, rtol=0, atol=1e-15) & (s[:, 0] == 1.0)
    assert bool((x_failed ^ y_failed).all()), "exactly one lateral axis must be scaled in every row"
    # Binomial(4000, 1/2): sigma = 31.6; 6 sigma ~ 190.
    assert abs(int(x_failed.sum()) - n / 2) < 190, int(x_failed.sum())


def test_engine_failure_never():
    sim = LanderSim(failure_spec(0.0), 2000, gen(12))
    np.testing.assert_array_equal(sim.rows.params.thrust_scale.numpy(), np.ones((2000, 3)))


def test_engine_failure_half():
    n = 10000
    s = LanderSim(failure_spec(0.5), n, gen(13)).rows.params.thrust_scale.numpy()
    failed = s[:, 2] != 1.0
    healthy = (s == 1.0).all(axis=1)
    assert bool((failed ^ healthy).all())
    # Failed rows have exactly one lateral axis scaled.
    lateral_scaled = (s[failed, :2] != 1.0).sum(axis=1)
    np.testing.assert_array_equal(lateral_scaled, 1)
    # Binomial(10000, 1/2): sigma = 50; 6 sigma = 300.
    assert abs(int(failed.sum()) - n / 2) < 300, int(failed.sum())


def test_mars_thrust_with_failure_scale():
    lo, hi = 2000.0, 24000.0
    scale_x = t64([[1 / 2.5, 1.0, 1 / 1.5]])
    scale_y = t64([[1.0, 1 / 2.5, 1 / 1.5]])
    # |a T_max| = 24000 * 0.7 = 16800: inside the range before and after the failure.
    a = t64([[0.2, 0.3, 0.6]])
    out = physics.mars_thrust(a, scale_x, lo, hi)
    torch.testing.assert_close(out, t64([[4800.0 / 2.5, 7200.0, 14400.0 / 1.5]]), rtol=1e-14, atol=0)
    out = physics.mars_thrust(a, scale_y, lo, hi)
    torch.testing.assert_close(out, t64([[4800.0, 7200.0 / 2.5, 14400.0 / 1.5]]), rtol=1e-14, atol=0)
    # Commanded beyond T_max: clipped to 24000 first, then divided.
    out = physics.mars_thrust(t64([[3.0, 0.0, 0.0]]), scale_x, lo, hi)
    torch.testing.assert_close(out, t64([[24000.0 / 2.5, 0.0, 0.0]]), rtol=1e-14, atol=0)
    # 2400 N straight up, divided by 1.5 = 1600 N: clipped again up to T_min.
    out = physics.mars_thrust(t64([[0.0, 0.0, 0.1]]), scale_x, lo, hi)
    torch.testing.assert_close(out, t64([[0.0, 0.0, 2000.0]]), rtol=1e-14, atol=0)
    # A direction change by the failure is kept by the second clip.
    a = t64([[0.05, 0.0, 0.05]])  # 1200 / 1200 -> clipped to norm 2000 at 45 deg
    out = physics.mars_thrust(a, scale_x, lo, hi)
    d = np.array([1.0 / 2.5, 0.0, 1.0 / 1.5])
    d = d / np.linalg.norm(d) * 2000.0
    np.testing.assert_allclose(out[0].numpy(), d, rtol=1e-12)


def test_simulator_applies_failure_scale():
    sim = LanderSim(failure_spec(1.0), 50, gen(5))
    a = t64([[0.2, 0.3, 0.6]]).expand(50, 3)
    T = sim.thrust(a).numpy()
    expected = np.array([4800.0, 7200.0, 14400.0]) * sim.rows.params.thrust_scale.numpy()
    np.testing.assert_allclose(T, expected, rtol=1e-13)


# -------------------------------------------------------------- estimate bias
def set_rows(sim, **fields):
    """Set state fields (r, v, m, t, range_min) or episode parameters by name."""
    for name, value in fields.items():
        part = sim.rows.state if hasattr(sim.rows.state, name) else sim.rows.params
        current = getattr(part, name)
        setattr(part, name, torch.as_tensor(value, dtype=current.dtype).reshape(current.shape).clone())


def one_row_sim(spec=None, *, r, v, m=2000.0, v0=None, env_accel=G_MARS, **extra):
    """A one-episode sim whose state is set by hand (no randomness left)."""
    spec = spec or LanderSpec()
    sim = LanderSim(spec, 1, gen(0))
    r, v = t64([r]), t64([v])
    set_rows(sim, r=r, v=v, m=t64([m]), mass0=t64([m]), t=t64([0.0]),
             shaping_speed=t64([float(v.norm()) if v0 is None else v0]), range_min=r.norm(dim=-1),
             env_accel=t64([env_accel]), thrust_scale=torch.ones(1, 3, dtype=F64),
             bias_r=torch.zeros(1, 3, dtype=F64), bias_v=torch.zeros(1, 3, dtype=F64))
    for name, value in extra.items():
        set_rows(sim, **{name: t64(value)})
    return sim


def exp4_spec(mode="per_axis"):
    if mode == "per_axis":
        b = box((-0.1, 0.1), (-0.1, 0.1), (-0.1, 0.1))
    else:
        b = box((-0.1, 0.1))
    return replace(LanderSpec(), bias=EstimateBias(position=b, velocity=b, mode=mode))


def test_estimate_bias_per_axis():
    sim = LanderSim(exp4_spec(), 500, gen(21))
    rows = sim.rows
    br, bv = rows.params.bias_r.numpy(), rows.params.bias_v.numpy()
    assert (np.abs(br) <= 0.1).all() and (np.abs(bv) <= 0.1).all()
    assert np.std(br[:, 0] - br[:, 1]) > 0.01, "per-axis biases must differ between axes"
    r, v = rows.state.r.numpy(), rows.state.v.numpy()
    r_est, v_est = sim.estimate()
    np.testing.assert_allclose(r_est.numpy(), r + br * np.abs(r), rtol=1e-15)
    np.testing.assert_allclose(v_est.numpy(), v + bv * np.abs(v), rtol=1e-15)
    # Hand example: r = (-100, 50, 2000), p_r = (0.1, -0.1, 0.05) -> (-90, 45, 2100).
    sim = one_row_sim(exp4_spec(), r=(-100, 50, 2000), v=(-20, 10, -80),
                      bias_r=[[0.1, -0.1, 0.05]], bias_v=[[-0.05, 0.1, 0.1]])
    r_est, v_est = sim.estimate()
    np.testing.assert_allclose(r_est.numpy(), [[-90.0, 45.0, 2100.0]], rtol=1e-14)
    np.testing.assert_allclose(v_est.numpy(), [[-21.0, 11.0, -72.0]], rtol=1e-14)
    obs = sim.observe()
    np.testing.assert_allclose(obs.position.numpy(), r_est.numpy(), rtol=0)
    assert float(obs.vector[0, 3]) == pytest.approx(2100.0), "observed altitude must be the biased estimate"


def test_estimate_bias_norm_mode():
    sim = LanderSim(exp4_spec("norm"), 200, gen(22))
    rows = sim.rows
    br = rows.params.bias_r.numpy()
    np.testing.assert_array_equal(br[:, 0], br[:, 1])  # one scalar per episode
    np.testing.assert_array_equal(br[:, 0], br[:, 2])
    r, v = rows.state.r.numpy(), rows.state.v.numpy()
    r_est, v_est = sim.estimate()
    np.testing.assert_allclose(r_est.numpy(), r + br * np.linalg.norm(r, axis=1, keepdims=True), rtol=1e-14)
    np.testing.assert_allclose(v_est.numpy(), v + rows.params.bias_v.numpy() * np.linalg.norm(v, axis=1, keepdims=True),
                               rtol=1e-14)
    # Hand example: |r| = |(300, 400, 1200)| = 1300, p = 0.1 -> r + 130.
    sim = one_row_sim(exp4_spec("norm"), r=(300, 400, 1200), v=(0, 0, -50),
                      bias_r=[[0.1, 0.1, 0.1]], bias_v=[[-0.1, -0.1, -0.1]])
    r_est, v_est = sim.estimate()
    np.testing.assert_allclose(r_est.numpy(), [[430.0, 530.0, 1330.0]], rtol=1e-14)
    np.testing.assert_allclose(v_est.numpy(), [[-5.0, -5.0, -55.0]], rtol=1e-14)


def test_rewards_use_true_state():
    state = dict(r=(300, -200, 1500), v=(-30, 10, -60), m=1950.0, v0=90.0)
    unbiased = one_row_sim(exp4_spec(), **state)
    biased = one_row_sim(exp4_spec(), **state, bias_r=[[0.1, -0.1, 0.08]], bias_v=[[-0.09, 0.1, 0.07]])
    assert not torch.allclose(biased.observe().vector, unbiased.observe().vector), "bias must change the observation"
    action = t64([[0.1, -0.05, 0.6]])
    out_u, out_b = unbiased.step(action), biased.step(action)
    assert float(out_b.reward_shaping[0]) == float(out_u.reward_shaping[0])
    assert float(out_b.reward_terminal[0]) == float(out_u.reward_terminal[0])
    torch.testing.assert_close(biased.rows.state.r, unbiased.rows.state.r, rtol=0, atol=0)
    torch.testing.assert_close(biased.rows.state.v, unbiased.rows.state.v, rtol=0, atol=0)


def test_landing_bonus_uses_true_state():
    # The true touchdown is good; the (absurdly) biased estimate would be outside
    # r_lim and v_lim, so a bonus computed on the estimate would be 0.
    state = dict(r=(0.5, -0.3, 0.1), v=(0.0, 0.0, -1.0))
    sim = one_row_sim(exp4_spec(), **state, bias_r=[[10.0, 10.0, 10.0]], bias_v=[[-3.0, -3.0, -3.0]])
    r_est, v_est = sim.estimate()
    assert float(r_est.norm()) > 5.0 and float(v_est.norm()) > 2.0
    out = sim.step(torch.zeros(1, 3, dtype=F64))
    assert bool(out.terminated[0]) and bool(out.success[0])
    assert float(out.reward_terminal[0]) == 10.0


# ------------------------------------------------------------ shaping field
def hand_vtarg(r, v, v0, tau1=20.0, tau2=100.0):
    """Paper Eqs. (vtarg1a-e), written out with plain Python floats."""
    if r[2] > 15.0:
        r_hat = [r[0], r[1], r[2] - 15.0]
        v_hat = [v[0], v[1], v[2] + 2.0]
        tau = tau1
    else:
        r_hat = [0.0, 0.0, r[2]]
        v_hat = [v[0], v[1], v[2] + 1.0]
        tau = tau2
    nr = math.sqrt(sum(c * c for c in r_hat))
    nv = math.sqrt(sum(c * c for c in v_hat))
    t_go = nr / nv
    factor = -v0 * (1.0 - math.exp(-t_go / tau)) / nr
    return [factor * c for c in r_hat], t_go


def test_target_velocity_above_15m_by_hand():
    # r_hat = (100, -50, 500): |r_hat| = sqrt(262500); v_hat = (-10, 5, -38): |v_hat| = sqrt(1569).
    r, v, v0 = (100.0, -50.0, 515.0), (-10.0, 5.0, -40.0), 80.0
    t_go = math.sqrt(262500.0) / math.sqrt(1569.0)
    assert t_go == pytest.approx(12.934605, abs=1e-6)
    k = 80.0 * (1.0 - math.exp(-t_go / 20.0)) / math.sqrt(262500.0)
    expected = [-100.0 * k, 50.0 * k, -500.0 * k]
    vt, tg = target_velocity(t64([r]), t64([v]), t64([v0]), ShapingField())
    np.testing.assert_allclose(vt[0].numpy(), expected, rtol=1e-13)
    assert float(tg[0]) == pytest.approx(t_go, rel=1e-13)
    assert hand_vtarg(r, v, v0)[0] == pytest.approx(expected, rel=1e-13)


def test_target_velocity_below_15m_by_hand():
    # Below 15 m: r_hat = (0, 0, 10), v_hat = (0.5, -0.5, -2): purely vertical target.
    r, v, v0 = (3.0, 4.0, 10.0), (0.5, -0.5, -3.0), 70.0
    t_go = 10.0 / math.sqrt(4.5)
    expected = [0.0, 0.0, -70.0 * (1.0 - math.exp(-t_go / 100.0))]
    vt, tg = target_velocity(t64([r]), t64([v]), t64([v0]), ShapingField())
    np.testing.assert_allclose(vt[0].numpy(), expected, rtol=1e-13, atol=1e-15)
    assert float(tg[0]) == pytest.approx(t_go, rel=1e-13)


def test_target_velocity_batch_and_boundary():
    g = torch.Generator().manual_seed(7)
    n = 200
    r = torch.rand(n, 3, generator=g, dtype=F64) * t64([2000, 2000, 60]) - t64([1000, 1000, 0])
    r[0, 2] = 15.0  # the boundary belongs to the low branch ("if r_2 > 15")
    v = (torch.rand(n, 3, generator=g, dtype=F64) - 0.5) * 100
    v0 = 50 + 50 * torch.rand(n, generator=g, dtype=F64)
    vt, tg = target_velocity(r, v, v0, ShapingField())
    for i in range(n):
        e_vt, e_tg = hand_vtarg(r[i].tolist(), v[i].tolist(), float(v0[i]))
        np.testing.assert_allclose(vt[i].numpy(), e_vt, rtol=1e-12, atol=1e-12)
        assert float(tg[i]) == pytest.approx(e_tg, rel=1e-12)
    assert float(vt[0, 0]) == 0.0 and float(vt[0, 1]) == 0.0


# ------------------------------------------------------- one reward step
def test_one_step_shaping_reward_by_hand():
    r0, v0 = np.array([50.0, 20.0, 500.0]), np.array([-5.0, 2.0, -30.0])
    m0, field_v0 = 1900.0, 60.0
    env = np.array([0.1, -0.05, -3.7114 + 0.02])
    sim = one_row_sim(r=tuple(r0), v=tuple(v0), m=m0, v0=field_v0, env_accel=tuple(env))
    action = t64([[0.1, -0.2, 0.5]])
    out = sim.step(action)
    T = np.array([1500.0, -3000.0, 7500.0])  # a * T_max, |T| = 8215.8 inside the range
    np.testing.assert_allclose(out.thrust[0].numpy(), T, rtol=1e-14)
    # Post-step state from the closed form over the 0.2 s navigation period.
    r1, v1, m1 = tsiolkovsky(r0, v0, m0, T, env, 0.2)
    np.testing.assert_allclose(sim.rows.state.r[0].numpy(), r1, rtol=1e-12)
    np.testing.assert_allclose(sim.rows.state.v[0].numpy(), v1, rtol=1e-12)
    assert float(sim.rows.state.m[0]) == pytest.approx(m1, rel=1e-13)
    assert float(sim.rows.state.t[0]) == pytest.approx(0.2, abs=1e-12)
    vt, _ = hand_vtarg(list(r1), list(v1), field_v0)
    expected = -0.01 * np.linalg.norm(v1 - np.array(vt)) - 0.05 * np.linalg.norm(T) / 15000.0 + 0.01
    assert float(out.reward_shaping[0]) == pytest.approx(expected, abs=1e-11)
    # The reward is on the post-step state, not the pre-step one.
    vt0, _ = hand_vtarg(list(r0), list(v0), field_v0)
    before = -0.01 * np.linalg.norm(v0 - np.array(vt0)) - 0.05 * np.linalg.norm(T) / 15000.0 + 0.01
    assert abs(before - expected) > 1e-4
    assert float(out.reward_terminal[0]) == 0.0
    assert not bool(out.done[0]) and int(out.outcome[0]) == RUNNING


@pytest.mark.parametrize("r, v, bonus", [
    ((0.5, -0.3, 0.1), (0.0, 0.0, -1.0), 10.0),   # slow, vertical, on target
    ((0.5, -0.3, 0.1), (0.0, 0.0, -5.0), 0.0),    # too fast
    ((6.0, 0.0, 0.1), (0.0, 0.0, -1.0), 0.0),     # outside r_lim = 5 m
    ((0.5, 0.0, 0.1), (1.0, 0.0, -1.0), 0.0),     # glideslope 45 deg < 79 deg
], ids=["good", "too-fast", "too-far", "glideslope"])
def test_terminal_bonus(r, v, bonus):
    spec = replace(LanderSpec(), reward=RewardSpec(glideslope="velocity"))
    sim = one_row_sim(spec, r=r, v=v)
    out = sim.step(torch.zeros(1, 3, dtype=F64))  # T_min straight up
    assert bool(out.terminated[0]) and not bool(out.truncated[0])
    assert int(out.outcome[0]) == LANDED
    assert float(out.reward_terminal[0]) == bonus
    assert bool(out.success[0]) == (bonus > 0)
    # Sub-stepping stops at the first state below z = 0.
    z = float(sim.rows.state.r[0, 2])
    speed = abs(v[2]) + 0.05 * 3.7114
    assert -0.05 * speed - 1e-9 < z < 0.0
    assert float(sim.rows.state.t[0]) < 0.2 - 1e-9
    # The shaping reward is still paid on the touchdown step.
    assert float(out.reward_shaping[0]) < 0.01


def test_touchdown_row_frozen_by_later_steps():
    sim = one_row_sim(r=(0.0, 0.0, 0.1), v=(0.0, 0.0, -1.0))
    sim.step(torch.zeros(1, 3, dtype=F64))
    r, v, m, t = (sim.rows.state.r.clone(), sim.rows.state.v.clone(), sim.rows.state.m.clone(), sim.rows.state.t.clone())
    out = sim.step(torch.zeros(1, 3, dtype=F64))
    assert bool(out.terminated[0])
    torch.testing.assert_close(sim.rows.state.r, r, rtol=0, atol=0)
    torch.testing.assert_close(sim.rows.state.v, v, rtol=0, atol=0)
    torch.testing.assert_close(sim.rows.state.m, m, rtol=0, atol=0)
    torch.testing.assert_close(sim.rows.state.t, t, rtol=0, atol=0)


# --------------------------------------------------------------- termination
def test_timeout_at_100s_is_truncation():
    # High up, falling slowly (T_min up against Mars gravity): 100 s end without touchdown.
    sim = one_row_sim(r=(10.0, -5.0, 50000.0), v=(0.0, 0.0, 0.0))
    action = torch.zeros(1, 3, dtype=F64)
    for k in range(1, 500):
        out = sim.step(action)
        assert not bool(out.done[0]), f"finished early at step {k}, t = {float(sim.rows.state.t[0])}"
    out = sim.step(action)
    assert float(sim.rows.state.t[0]) == pytest.approx(100.0, abs=1e-9)
    assert bool(out.truncated[0]) and not bool(out.terminated[0])
    assert int(out.outcome[0]) == TIMEOUT
    assert float(out.reward_terminal[0]) == 0.0
    assert sim.max_steps >= 500


def test_divergence_is_truncation():
    # T_min (2000 N on 2000 kg = 1 m/s^2) balanced by a 1 m/s^2 downward env
    # acceleration: nearly straight flight over the target at z ~ 1000 m.
    sim = one_row_sim(r=(-1000.0, 0.0, 1000.0), v=(100.0, 0.0, 0.0), env_accel=(0.0, 0.0, -1.0))
    action = torch.zeros(1, 3, dtype=F64)
    range_min = float(sim.rows.state.r.norm())
    for k in range(1, 500):
        out = sim.step(action)
        dist = float(sim.rows.state.r.norm())
        range_min = min(range_min, dist)
        assert float(sim.rows.state.range_min[0]) == pytest.approx(range_min, rel=1e-14)
        if out.done[0]:
            break
    else:
        pytest.fail("never diverged")
    assert dist > range_min + 500.0
    assert range_min < 1001.0  # it did pass over the target first
    assert bool(out.truncated[0]) and not bool(out.terminated[0])
    assert int(out.outcome[0]) == DIVERGED
    # sqrt(x^2 + 1000^2) > 1500 m once x > 1118 m, i.e. t ~ 21.2 s.
    t = float(sim.rows.state.t[0])
    assert 20.5 < t < 22.5, t


def test_path_glideslope_against_a_hand_computed_path():
    """gs = |dz| / |dxy| from the latest earlier position more than 2 m away in altitude;
    none -> gs = 100 (REFERENCE)."""
    path = t64([[[30.0, 0.0, 10.0], [4.0, 0.0, 4.0], [3.0, 0.0, 3.0], [1.0, 0.0, 1.5], [0.0, 0.0, 0.0]],
                [[0.0, 0.0, 1.0], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    r = t64([[0.5, 0.0, -0.1], [0.2, 0.0, -0.1]])
    count = torch.tensor([4, 2])  # the last position of row 0 and three of row 1 are not stored yet
    got = physics.path_glideslope_deg(path, count, r, 2.0)
    # Row 0: [3, 0, 3] is the latest more than 2 m above z = -0.1 ([1, 0, 1.5] is only 1.6 m).
    assert torch.allclose(got, torch.rad2deg(torch.atan(t64([3.1 / 2.5, 100.0]))))


def test_the_simulators_recent_steps_first_search_finds_the_whole_path_search_reference():
    """LanderSim looks for the path reference in the latest steps first, then in the whole
    path: on random paths (references recent, old and absent) it gives the one-search answer."""
    from gnc_meta.sim.lander import RECENT_PATH_STEPS

    g = torch.Generator().manual_seed(0)
    sim = LanderSim(LanderSpec(), 400, g)
    for scale in (0.3, 1.0, 3.0, 30.0):  # small scales: most references older than the window
        sim.path.copy_(scale * torch.randn(sim.path.shape, generator=g, dtype=torch.float64))
        sim.path_count.copy_(torch.randint(0, sim.path.shape[0], (400,), generator=g))
        sim.path_count[:20] = torch.arange(20)  # shorter than the window, and empty
        episode = torch.randperm(400, generator=g)[:300]
        r = torch.randn(300, 3, generator=g, dtype=torch.float64)
        got = sim._glideslope(episode, r, r)
        want = physics.path_glideslope_deg(sim.path[:, episode].transpose(0, 1), sim.path_count[episode], r, 2.0)
        assert torch.equal(got.nan_to_num(-1.0), want.nan_to_num(-1.0)), scale
    assert RECENT_PATH_STEPS < sim.path.shape[0]


def test_path_glideslope_bonus_follows_the_path_not_the_touchdown_velocity():
    """A vertical descent touching down with a sideways kick earns the bonus under the path
    definition and loses it under the velocity angle; a 45 deg approach loses it under both."""
    def final_bonus(definition, slope):
        spec = replace(LanderSpec(), reward=RewardSpec(glideslope=definition))
        sim = one_row_sim(spec, r=(0.0, 0.0, 3.0), v=(0.0, 0.0, -1.2))
        for z in (3.0, 2.5, 2.0, 1.5, 1.0, 0.5):  # the navigation-step positions, set by hand
            sim.rows.state.r, sim.rows.state.v = t64([[slope * z, 0.0, z]]), t64([[-slope * 1.2, 0.0, -1.2]])
            assert not bool(sim.step(torch.zeros(1, 3, dtype=F64)).terminated[0])
        kick = -1.2 if slope else 0.6  # the last step's lateral velocity
        sim.rows.state.r, sim.rows.state.v = t64([[slope * 0.1, 0.0, 0.1]]), t64([[kick, 0.0, -1.2]])
        out = sim.step(torch.zeros(1, 3, dtype=F64))
        assert bool(out.terminated[0]) and float(sim.rows.state.v.norm()) < 2.0
        return float(out.reward_terminal[0])

    assert final_bonus("path", 0.0) == 10.0
    assert final_bonus("velocity", 0.0) == 0.0
    assert final_bonus("path", 1.0) == 0.0
    assert final_bonus("velocity", 1.0) == 0.0
