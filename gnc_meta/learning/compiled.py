"""The rollout's lockstep step (`ppo.policy_step`) compiled with torch.compile, or not.

Why: a training rollout steps 30 episodes together, and at 30 rows a step costs per-operator
overhead, not arithmetic (about 420 ATen operators: simulator, observation, policy). Inductor
fuses them into a few C++ loops: the rollout is 2 to 4.5x faster (benchmarks/bench_training.py
prints the ratio), at the price of compiling for 5 to 35 s once per process (cached on disk by
torch afterwards).

The compiled step computes what the eager one does, in another order: fused float32
arithmetic in the policy (and contracted float64 in the simulator) differs in the last bits,
so observations agree to about 1e-7 relative and a training's learning curve agrees with the
eager one's to float tolerance over tens of updates, then drifts as any float change would
(docs/fidelity.md, "Compiled rollouts"). A given mode is deterministic: a resumed training
equals an uninterrupted one in the same mode.

Chosen automatically: compiled when the training has at least COMPILE_MIN_UPDATES updates to
run (shorter ones would not earn the compile time back) and a C++ compiler is found; before it
is used, the compiled step is run beside the eager one on throwaway episodes, and any error or
disagreement falls back to the eager step with one warning. ``GNC_META_COMPILE=0`` always
uses the eager step, ``=1`` compiles whatever the length.
"""

from __future__ import annotations

import logging
import os
import shutil
import warnings
from typing import Callable

import torch

from gnc_meta.learning.ppo import policy_step
from gnc_meta.sim.sensors import StateFeatures

ENV_VAR = "GNC_META_COMPILE"
COMPILE_MIN_UPDATES = 100
"""A compile costs 5 to 35 s and saves 0.1 to 1 s per update (exp1 to exp6)."""
CHECK_STEPS = 4
CHECK_RTOL = 1e-4
"""Compiled and eager observations of the check agree to ~1e-7; a real miscompile is far off."""

_compiled: Callable | None = None


def _compiler_found() -> bool:
    return any(shutil.which(c) for c in (os.environ.get("CXX", ""), "g++", "c++", "clang++") if c)


def _keep_ray_casts_eager() -> None:
    """Run the ray casts of the surfaces that ask for it (`eager_under_compile`) eagerly inside
    the compiled step: their data-dependent shapes and the numba / Embree calls would cut them
    into many small graphs, slower than running them as they are. Applied here rather than by
    a decorator on the methods, because torch.compiler.disable imports dynamo, 1 to 2 s of
    every command's start. The surfaces are made (with the simulator) before the step is."""
    from gnc_meta.sim.casters import eager_surface_classes

    for cls in eager_surface_classes():
        if not getattr(cls.ray_cast, "_gnc_meta_eager", False):
            cls.ray_cast = torch.compiler.disable(cls.ray_cast)
            cls.ray_cast._gnc_meta_eager = True


def _compiled_step() -> Callable:
    global _compiled
    if _compiled is None:
        _keep_ray_casts_eager()
        # The simulator's data-dependent branches (any landed row?) are graph breaks by design;
        # dynamo would print a warning for each.
        torch._logging.set_logs(dynamo=logging.ERROR)
        # Each experiment (and policy shape) compiles its own graph; a Ray worker of `reproduce`
        # trains many rows in one process, past dynamo's default of 8 per function.
        torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
        # cpp_wrapper: the code that allocates the graph's buffers and calls its kernels is C++
        # rather than Python; a rollout step's ~40 buffer allocations were a third of its time.
        _compiled = torch.compile(policy_step, dynamic=False, options={"cpp_wrapper": True})
    return _compiled


def wanted(updates: int) -> bool:
    """Whether a training with `updates` updates left should compile its rollouts."""
    setting = os.environ.get(ENV_VAR, "").strip()
    if setting in ("0", "1"):
        return setting == "1"
    return updates >= COMPILE_MIN_UPDATES and _compiler_found()


def _agree(a: torch.Tensor, b: torch.Tensor) -> bool:
    if not a.is_floating_point():
        return bool(torch.equal(a, b))
    return bool(torch.allclose(a, b, rtol=CHECK_RTOL, atol=CHECK_RTOL))


def check(make_sim: Callable, policy, scaler, episodes: int, step: Callable) -> bool:
    """Run `step` and the eager step side by side on two identical throwaway batches (their own
    generator: the training's random streams are untouched); raise if they disagree. Returns
    whether the step is one graph (its simulator casts no rays)."""
    sims = [make_sim(episodes, torch.Generator().manual_seed(20_240_601)) for _ in range(2)]
    device = policy.log_var.device
    h = (torch.zeros(1, episodes, policy.trunk.hidden_size, device=device)
         if policy.trunk.recurrent else None)
    hs = [h, h]
    std = (0.5 * policy.log_var.detach()).exp()
    noise_gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for _ in range(CHECK_STEPS):
            noise = torch.randn((episodes, policy.log_var.shape[0]), generator=noise_gen).to(device)
            outs = []
            for i, fn in enumerate((policy_step, step)):
                rec = fn(sims[i], policy, scaler, hs[i], noise, std)
                hs[i] = rec.h
                outs.append((rec.raw, rec.action, rec.logp, rec.reward_shaping, rec.done)
                            + ((rec.privileged,) if rec.privileged is not None else ()))
            for a, b in zip(*outs):
                if not _agree(a, b):
                    raise RuntimeError("the compiled rollout step disagrees with the eager one")
    return not casts_rays(sims[0])


def rollout_step(make_sim: Callable, policy, scaler, episodes: int, updates: int) -> tuple[Callable, str]:
    """The step `ppo.collect` should use for a training with `updates` updates left, and its
    name for the manifest ("compiled" or "eager")."""
    if not wanted(updates):
        return policy_step, "eager"
    try:
        step = _compiled_step()
        one_graph = check(make_sim, policy, scaler, episodes, step)
    except Exception as err:  # no working compiler, an unsupported operator, a miscompile, ...
        first = (f"{type(err).__name__}: {err}".strip().splitlines() or [""])[0][:300]
        warnings.warn(f"torch.compile of the rollout step failed, using the eager step ({first}); "
                      f"set {ENV_VAR}=0 to skip the attempt", RuntimeWarning, stacklevel=2)
        return policy_step, "eager"
    return (_without_guard_checks(step) if one_graph else step), "compiled"


def casts_rays(sim) -> bool:
    """Whether the simulator's sensors cast rays. Its compiled step is then several graphs
    around the eager casts (`_keep_ray_casts_eager`), and dynamo compiles the code after a
    break only when a rollout first reaches it, so that step must keep its guards."""
    return not isinstance(sim.spec.observation, StateFeatures)


def _without_guard_checks(step: Callable) -> Callable:
    """`step` run without re-checking its ~580 guards (the sim's and the networks' attributes)
    at every call: a quarter of a training rollout's time. Only for a step that is one graph
    (`casts_rays` false): after a graph break dynamo may still have code to compile, which this
    stance refuses ("Recompilation triggered with skip_guard_eval_unsafe"). Safe here because
    `check` has just compiled the graph for exactly these inputs (same spec, shapes, dtypes,
    modules), and a training's steps never change them; dynamo still checks what tells this graph
    from the others cached in the process (other experiments trained by the same worker). Never hand it
    inputs that `check` did not compile first: they would run another graph (a spec with
    another Isp runs the first spec's constants; tests/test_compiled.py)."""

    def unguarded(*args):
        with torch.compiler.set_stance(skip_guard_eval_unsafe=True):
            return step(*args)

    return unguarded
