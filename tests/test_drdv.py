"""DR/DV: the t_go quartic and closed-loop behaviour on the Mars experiments."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from gnc_meta import evaluation, experiments
from gnc_meta.guidance.drdv import DrdvController, smallest_positive_root, time_to_go
from gnc_meta.guidance.drdv_config import DrdvConfig
from gnc_meta.sim.spec import TerminationSpec, box

F64 = torch.float64
G = torch.tensor([0.0, 0.0, -3.7114], dtype=F64)

# Paper Table 'Mars Lander Initial Conditions for Optimization'.
R_LOW, R_HIGH = torch.tensor([0.0, -1000.0, 2300.0], dtype=F64), torch.tensor([2000.0, 1000.0, 2400.0], dtype=F64)
V_LOW, V_HIGH = torch.tensor([-70.0, -30.0, -90.0], dtype=F64), torch.tensor([-10.0, 30.0, -70.0], dtype=F64)


def realistic_states(n: int, seed: int):
    """States from the IC table, each scaled by an independent factor in [0.01, 1]
    (so r and v shrink along a descent at different rates)."""
    g = torch.Generator().manual_seed(seed)
    r = R_LOW + (R_HIGH - R_LOW) * torch.rand(n, 3, generator=g, dtype=F64)
    v = V_LOW + (V_HIGH - V_LOW) * torch.rand(n, 3, generator=g, dtype=F64)
    r = r * (0.01 + 0.99 * torch.rand(n, 1, generator=g, dtype=F64))
    v = v * (0.01 + 0.99 * torch.rand(n, 1, generator=g, dtype=F64))
    return r, v


def quartic_coeffs(r, v, g):
    n = r.shape[0]
    a = torch.full((n,), 0.5 * float(g.dot(g)), dtype=F64)
    return torch.stack([a, torch.zeros(n, dtype=F64), -2.0 * (v * v).sum(-1), -12.0 * (v * r).sum(-1),
                        -18.0 * (r * r).sum(-1)], dim=-1)


def quartic(coeffs, t):
    c4, c3, c2, c1, c0 = coeffs.unbind(-1)
    return (((c4 * t + c3) * t + c2) * t + c1) * t + c0


@pytest.mark.parametrize("seed", [0, 1])
def test_time_to_go_matches_eigenvalue_oracle(seed):
    r, v = realistic_states(5000, seed)
    t_go = time_to_go(r, v, G, 1e-3)
    coeffs = quartic_coeffs(r, v, G)
    oracle, found = smallest_positive_root(coeffs)
    assert bool(found.all()), "c0 < 0 < c4: a positive root always exists"
    rel = ((t_go - oracle).abs() / oracle).max()
    assert float(rel) < 1e-8, f"max relative difference {float(rel):.3g}"


def test_time_to_go_is_a_root():
    r, v = realistic_states(5000, 2)
    t_go = time_to_go(r, v, G, 1e-3)
    coeffs = quartic_coeffs(r, v, G)
    f = quartic(coeffs, t_go)
    c4, _, c2, c1, c0 = coeffs.unbind(-1)
    size = c4 * t_go**4 + c2.abs() * t_go**2 + c1.abs() * t_go + c0.abs()
    assert float((f.abs() / size).max()) < 1e-10
    assert bool((t_go > 0).all())
    # It is the smallest positive root: the quartic is negative on (0, t_go)
    # (c0 < 0 and no sign change before the first positive root).
    for frac in (0.1, 0.5, 0.9, 0.999):
        assert bool((quartic(coeffs, frac * t_go) < 0).all())


def test_time_to_go_hand_example():
    # r = (0, 0, h), v = 0: (g^2/2) t^4 = 18 h^2 -> t = (36 h^2 / g^2)^(1/4) = sqrt(6 h / g).
    h = 1000.0
    r = torch.tensor([[0.0, 0.0, h]], dtype=F64)
    v = torch.zeros(1, 3, dtype=F64)
    t_go = time_to_go(r, v, G, 1e-3)
    assert float(t_go[0]) == pytest.approx((6 * h / 3.7114) ** 0.5, rel=1e-12)


def test_time_to_go_zero_gravity_fallback():
    r, v = realistic_states(100, 3)
    t_go = time_to_go(r, v, torch.zeros(3, dtype=F64), 1e-3)
    expected = r.norm(dim=-1) / v.norm(dim=-1)
    torch.testing.assert_close(t_go, expected, rtol=1e-14, atol=0)


def test_time_to_go_floor():
    r, v = realistic_states(200, 4)
    t_go_free = time_to_go(r, v, G, 1e-3)
    floor = float(t_go_free.median())
    t_go = time_to_go(r, v, G, floor)
    assert bool((t_go >= floor).all())
    torch.testing.assert_close(t_go, t_go_free.clamp_min(floor), rtol=0, atol=0)
    # At rest on the target the quartic has only the root 0: t_go is the floor, finite.
    t0 = time_to_go(torch.zeros(2, 3, dtype=F64), torch.zeros(2, 3, dtype=F64), G, 1e-3)
    torch.testing.assert_close(t0, torch.full((2,), 1e-3, dtype=F64), rtol=0, atol=0)
    # Just above the target, almost at rest: finite and floored.
    r_small = torch.tensor([[1e-9, 0.0, 1e-9]], dtype=F64)
    v_small = torch.tensor([[0.0, 0.0, -1e-9]], dtype=F64)
    t_small = time_to_go(r_small, v_small, G, 0.5)
    assert bool(torch.isfinite(t_small).all()) and float(t_small[0]) >= 0.5


def test_acceleration_formula():
    cfg = DrdvConfig()
    ctl = DrdvController(cfg)
    r, v = realistic_states(50, 5)
    t = time_to_go(r, v, G, cfg.t_go_min_s).unsqueeze(-1)
    expected = -6.0 * r / t**2 - 4.0 * v / t - G
    torch.testing.assert_close(ctl.acceleration(r, v), expected, rtol=1e-14, atol=1e-14)
    no_g = DrdvController(replace(cfg, gravity_in_command=False))
    torch.testing.assert_close(no_g.acceleration(r, v), expected + G, rtol=1e-14, atol=1e-14)


def _drdv(name: str):
    spec = experiments.get(name)
    return spec, DrdvController(spec.drdv)


def test_drdv_lands_nominal_mars_without_disturbance():
    spec, ctl = _drdv("mars")
    sim = replace(spec.sim, disturbance_mps2=box((0, 0), (0, 0), (0, 0)))
    df, steps = evaluation.run_episodes(sim, ctl, 1000, seed=0)
    assert len(df) == 1000 and steps > 0
    np.testing.assert_array_equal(df[["env_accel_x", "env_accel_y"]].to_numpy(), 0.0)
    good = (df["r_f_norm_m"] < 1.0) & (df["v_f_norm_mps"] < 2.0)
    assert good.mean() >= 0.99, (f"only {100 * good.mean():.1f} % landed within 1 m and 2 m/s; "
                                 f"mean |r_f| {df['r_f_norm_m'].mean():.2f} m")
    assert (df["outcome"] == "landed").mean() >= 0.99


def test_drdv_fails_in_experiment_1():
    """Paper, Experiment 1: DR/DV misses by 144.9 m on average with the engine failure."""
    spec, ctl = _drdv("exp1")
    df, _ = evaluation.run_episodes(spec.sim, ctl, 500, seed=0)
    mean_r = df["r_f_norm_m"].mean()
    assert mean_r > 50.0, f"mean |r_f| = {mean_r:.1f} m; the paper reports a catastrophic 144.9 m"
    # The failure is what breaks it: the healthy episodes still land well.
    healthy = (df[["thrust_scale_x", "thrust_scale_y", "thrust_scale_z"]] == 1.0).all(axis=1)
    assert 0.4 < healthy.mean() < 0.6
    assert df.loc[healthy, "r_f_norm_m"].median() < 5.0
    assert df.loc[~healthy, "r_f_norm_m"].mean() > 100.0


def test_run_episodes_deterministic():
    spec, ctl = _drdv("exp1")
    # Low starts and a 30 s limit: a mix of touchdowns and timeouts, so rows are
    # removed at different steps, at a fraction of a full evaluation's cost.
    sim = replace(spec.sim, initial=replace(spec.sim.initial, position_m=box((0, 2000), (-1000, 1000), (100, 2400))),
                  termination=TerminationSpec(time_limit_s=30.0))
    a, steps_a = evaluation.run_episodes(sim, ctl, 64, seed=123)
    b, steps_b = evaluation.run_episodes(sim, ctl, 64, seed=123)
    assert set(a["outcome"]) == {"landed", "timeout"}
    pd.testing.assert_frame_equal(a, b)
    assert steps_a == steps_b
    # ICs are drawn before the first step, so a short time limit keeps these cheap.
    short = replace(sim, termination=TerminationSpec(time_limit_s=1.0))
    c, _ = evaluation.run_episodes(short, ctl, 64, seed=124)
    ic = [f"r0_{ax}" for ax in "xyz"] + [f"v0_{ax}" for ax in "xyz"] + ["mass0_kg"]
    assert not np.allclose(a[ic].to_numpy(), c[ic].to_numpy())
    assert (a["r0_x"] != c["r0_x"]).all()
    # Initial conditions depend only on the seed, not on the controller.
    other, _ = evaluation.run_episodes(short, DrdvController(replace(spec.drdv, use_true_mass=False)),
                                       64, seed=123)
    assert (other["outcome"] == "timeout").all()
    pd.testing.assert_frame_equal(a[ic], other[ic])
