"""The compiled rollout step (gnc_meta.learning.compiled): the same rollouts as the eager step to
float tolerance, and the eager step whenever it cannot be used."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
import torch

from gnc_meta import experiments
from gnc_meta.learning import compiled
from gnc_meta.learning.ppo import PPO, TrainConfig, collect, lander_factory, policy_step
from gnc_meta.sim.sensors import StateFeatures

needs_compiler = pytest.mark.skipif(not compiled._compiler_found(), reason="no C++ compiler for torch.compile")


def _agent(spec, recurrent: bool, seed: int = 0) -> PPO:
    torch.manual_seed(seed)
    return PPO(spec.training_sim.obs_dim, 3, TrainConfig(recurrent=recurrent, unroll_steps=20))


def _first_state_observed():
    """The registry's first experiment that observes its state. One compile costs 10 to 20 s of
    the suite; the other dynamics and the sensors compile other graphs, and `rollout_step`
    checks each training's own compiled step against the eager one before it uses it (the
    fallback tests below), so one experiment here tests the mechanism."""
    return [next(spec for spec in experiments.REGISTRY.values()
                 if isinstance(spec.training_sim.observation, StateFeatures))]


@needs_compiler
@pytest.mark.parametrize("spec", _first_state_observed(), ids=lambda s: s.name)
def test_compiled_rollout_agrees_with_eager(spec, monkeypatch):
    """Same episode lengths, observations within float tolerance, before and after an update
    (the compiled graph must read the current weights and scaler, not a copy)."""
    monkeypatch.setenv(compiled.ENV_VAR, "1")
    ppo = _agent(spec, recurrent=True)
    make_sim = lander_factory(spec.training_sim)
    step, mode = compiled.rollout_step(make_sim, ppo.policy, ppo.scaler, 6, updates=1)
    assert mode == "compiled" and step is not policy_step
    for it in range(2):
        runs = [collect(make_sim, ppo.policy, ppo.scaler, 6, torch.Generator().manual_seed(it),
                        torch.Generator().manual_seed(7), 20, fn) for fn in (policy_step, step)]
        (eager, raw_e), (comp, raw_c) = runs
        assert torch.equal(eager.mask, comp.mask)
        scale = raw_e.abs().amax(0).clamp_min(1.0)
        assert float(((raw_e - raw_c).abs() / scale).max()) < 1e-5
        assert float((eager.logp - comp.logp).abs().max()) < 1e-3
        ppo.scaler.update(raw_e)
        ppo.update(eager)  # changes the weights the next comparison runs with


def test_short_trainings_stay_eager(monkeypatch):
    monkeypatch.delenv(compiled.ENV_VAR, raising=False)
    assert not compiled.wanted(compiled.COMPILE_MIN_UPDATES - 1)
    monkeypatch.setenv(compiled.ENV_VAR, "0")
    assert not compiled.wanted(10 * compiled.COMPILE_MIN_UPDATES)
    monkeypatch.setenv(compiled.ENV_VAR, "1")
    assert compiled.wanted(1)


def _spec():
    return next(iter(experiments.REGISTRY.values()))


@pytest.mark.parametrize("failure", ["compile", "disagree"])
def test_falls_back_to_eager_with_one_warning(failure, monkeypatch):
    monkeypatch.setenv(compiled.ENV_VAR, "1")
    spec = _spec()
    ppo = _agent(spec, recurrent=False)

    def broken_compile():
        raise RuntimeError("no working C++ compiler")

    def wrong_step(sim, policy, scaler, h, noise, std):  # a "miscompile": the action is off
        return policy_step(sim, policy, scaler, h, noise + 1.0, std)

    if failure == "compile":
        monkeypatch.setattr(compiled, "_compiled_step", broken_compile)
    else:
        monkeypatch.setattr(compiled, "_compiled_step", lambda: wrong_step)
    with pytest.warns(RuntimeWarning, match="eager step"):
        step, mode = compiled.rollout_step(lander_factory(spec.training_sim), ppo.policy, ppo.scaler, 4, updates=500)
    assert mode == "eager" and step is policy_step


def test_cli_import_leaves_dynamo_unloaded_and_ray_casts_are_marked_once():
    code = "import sys, gnc_meta.cli.main; print('torch._dynamo' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"  # dynamo costs 1 to 2 s of every command's start

    from gnc_meta.sim.casters import make_surface

    # One surface of each kind the registry casts on (a DTM, a shape model): each class says
    # whether its ray cast stays eager, and the compiled step marks exactly those, once.
    specs = {type(s.sim.observation.surface): s.sim.observation.surface for s in experiments.REGISTRY.values()
             if getattr(s.sim.observation, "surface", None) is not None}
    classes = {type(make_surface(spec)) for spec in specs.values()}
    eager = [cls for cls in classes if getattr(cls, "eager_under_compile", False)]
    assert len(eager) >= 2  # the height field (numba) and the mesh (Embree)
    compiled._keep_ray_casts_eager()
    marked = [cls.ray_cast for cls in eager]
    compiled._keep_ray_casts_eager()
    assert all(getattr(fn, "_gnc_meta_eager", False) for fn in marked)
    assert [cls.ray_cast for cls in eager] == marked  # not wrapped twice
    assert not any(getattr(cls.ray_cast, "_gnc_meta_eager", False) for cls in classes - set(eager))


@needs_compiler
def test_unguarded_compiled_steps_keep_two_graphs_of_one_process_apart(monkeypatch):
    """The compiled step skips re-evaluating its guards at each call (a quarter of a rollout's
    time). A process that trains two simulators (a `reproduce` worker) compiles a graph for
    each: each training must still run its own, here two specs that differ only in one
    constant (the engines' Isp) and the batch size."""
    monkeypatch.setenv(compiled.ENV_VAR, "1")
    spec = _first_state_observed()[0].training_sim
    vehicle = dataclasses.replace(spec.vehicle, isp_s=spec.vehicle.isp_s / 3)
    sims = {"paper": (spec, 6), "weak engine": (dataclasses.replace(spec, vehicle=vehicle), 5)}
    ppo = _agent(_first_state_observed()[0], recurrent=True)
    steps = {name: compiled.rollout_step(lander_factory(s), ppo.policy, ppo.scaler, n, updates=1)[0]
             for name, (s, n) in sims.items()}
    for name in [*sims, *sims]:  # each graph used again after the other
        s, n = sims[name]
        runs = [collect(lander_factory(s), ppo.policy, ppo.scaler, n, torch.Generator().manual_seed(3),
                        torch.Generator().manual_seed(4), 20, fn) for fn in (policy_step, steps[name])]
        (eager, raw_e), (comp, raw_c) = runs
        assert torch.equal(eager.mask, comp.mask), name
        scale = raw_e.abs().amax(0).clamp_min(1.0)
        assert float(((raw_e - raw_c).abs() / scale).max()) < 1e-5, name


def _first_ray_casting():
    return [next(spec for spec in experiments.REGISTRY.values()
                 if not isinstance(spec.training_sim.observation, StateFeatures))]


@needs_compiler
@pytest.mark.parametrize("spec", _first_ray_casting(), ids=lambda s: s.name)
def test_a_ray_casting_step_keeps_its_guards_and_runs_whole_rollouts(spec, monkeypatch):
    """A sensor simulator's step is several graphs around the eager ray casts, and the code after
    a break is compiled when a rollout first reaches it: without its guards that compile would
    be refused mid-training (as it was, before this test, for exp3)."""
    monkeypatch.setenv(compiled.ENV_VAR, "1")
    ppo = _agent(spec, recurrent=True)
    make_sim = lander_factory(spec.training_sim)
    step, mode = compiled.rollout_step(make_sim, ppo.policy, ppo.scaler, 3, updates=1)
    assert mode == "compiled" and compiled.casts_rays(make_sim(1, torch.Generator().manual_seed(0)))
    rollout, raw = collect(make_sim, ppo.policy, ppo.scaler, 3, torch.Generator().manual_seed(5),
                           torch.Generator().manual_seed(6), 20, step)  # to every episode's end
    assert not rollout.mask[-1].any() and raw.shape[0] == rollout.steps


@needs_compiler
def test_compiled_rollout_records_the_privileged_features(monkeypatch):
    """A privileged critic's ground-truth features (TrainConfig.critic_input) come out of the
    compiled step as out of the eager one, step by step."""
    monkeypatch.setenv(compiled.ENV_VAR, "1")
    spec = _first_state_observed()[0]
    ppo = _agent(spec, recurrent=True)
    make_sim = lander_factory(spec.training_sim, privileged="shaping_altitude")
    step, mode = compiled.rollout_step(make_sim, ppo.policy, ppo.scaler, 5, updates=1)
    assert mode == "compiled"
    (eager, _), (comp, _) = [collect(make_sim, ppo.policy, ppo.scaler, 5, torch.Generator().manual_seed(2),
                                     torch.Generator().manual_seed(3), 20, fn) for fn in (policy_step, step)]
    assert torch.equal(eager.mask, comp.mask) and eager.raw_privileged.shape[-1] == 5
    scale = eager.raw_privileged.abs().amax((0, 1)).clamp_min(1.0)
    assert float(((eager.raw_privileged - comp.raw_privileged).abs() / scale).max()) < 1e-5
