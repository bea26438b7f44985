"""Variants of an experiment: one physics option changed, named NAME@key=value[,key=value].

`gnc-meta run exp1 --lateral-factor 2.5` trains and tests `exp1@lateral_factor=2.5`, whose
results live in their own directory, and every command accepts that name back. Each
experiment lists the options that make sense for it (`ExperimentSpec.options`); the
`run` subcommand of each experiment offers exactly those as flags.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

from gnc_meta.common.errors import UserError
from gnc_meta.experiments.base import ExperimentSpec
from gnc_meta.sim.spec import LanderSpec, box


class BadVariant(UserError, ValueError):
    pass


@dataclass(frozen=True)
class SimOption:
    """One physics option: how it changes a simulator, its range, and its --help line."""

    apply: Callable[[LanderSpec, float], LanderSpec]
    low: float  # the smallest value allowed
    low_inclusive: bool
    high: float  # the largest value allowed (inclusive; inf: none)
    expected: str  # the range, in words, for the error message
    help: str

    def check(self, value: float, name: str) -> float:
        above = value >= self.low if self.low_inclusive else value > self.low
        if not (above and value <= self.high and math.isfinite(value)):  # NaN fails every comparison
            raise BadVariant(f"{name} must be {self.expected}, got {value:g}")
        return value


def _with_failure(sim: LanderSpec, **changes) -> LanderSpec:
    return replace(sim, engine_failure=replace(sim.engine_failure, **changes))


def _with_bias(sim: LanderSpec, p: float) -> LanderSpec:
    b = box(*[(-p, p)] * 3)
    return replace(sim, bias=replace(sim.bias, position=b, velocity=b))


def _with_isp(sim: LanderSpec, isp: float) -> LanderSpec:
    return replace(sim, vehicle=replace(sim.vehicle, isp_s=isp))


def _with_asteroid(sim: LanderSpec, **boxes) -> LanderSpec:
    return replace(sim, asteroid=replace(sim.asteroid, **boxes))


def _symmetric(v: float):
    return box(*[(-v, v)] * 3)


_DIVISOR = "a finite divisor of the failed thrust, at least 1"  # a failed engine keeps 1 / factor of its thrust
SIM_OPTIONS: dict[str, SimOption] = {
    "lateral_factor": SimOption(lambda sim, v: _with_failure(sim, lateral_factor=v), 1.0, True, math.inf, _DIVISOR,
                                "Divisor of the failed x or y thrust (paper tables: 2.5; training: 2)."),
    "vertical_factor": SimOption(lambda sim, v: _with_failure(sim, vertical_factor=v), 1.0, True, math.inf, _DIVISOR,
                                 "Divisor of the z thrust on failure (paper: 1.5)."),
    "failure_prob": SimOption(lambda sim, v: _with_failure(sim, probability=v), 0.0, True, 1.0,
                              "a probability from 0 to 1", "Probability of an engine failure per episode (paper: 0.5)."),
    "isp": SimOption(_with_isp, 0.0, False, math.inf, "a finite positive number",
                     "Specific impulse in s (paper: 225 / 6 = 37.5)."),
    "bias": SimOption(_with_bias, 0.0, False, math.inf, "a finite positive number",
                      "Half-width of the per-axis bias fractions p_r, p_v (paper: 0.1)."),
    "rotation": SimOption(lambda sim, v: _with_asteroid(sim, rotation_radps=_symmetric(v)), 0.0, True, math.inf,
                          "a finite number >= 0", "Half-width of the asteroid's per-axis rotation rate in rad/s "
                          "(paper: 1e-3 in exp5, 1e-5 in exp6; 0: no rotation)."),
    "srp": SimOption(lambda sim, v: _with_asteroid(sim, srp_mps2=_symmetric(v)), 0.0, True, math.inf,
                     "a finite number >= 0", "Half-width of the per-axis solar radiation pressure acceleration in "
                     "m/s^2 (paper: 1e-6; 0: none)."),
}


def variant(spec: ExperimentSpec, **changes: float | None) -> ExperimentSpec:
    """`spec` with some physics options changed (None: unchanged), named after the changes;
    each value is range-checked and must be one of the experiment's options."""
    changed = {k: v for k, v in changes.items() if v is not None}
    if not changed:
        return spec
    sims = []
    for sim in (spec.sim, spec.training_sim):
        for key, value in changed.items():
            if key not in spec.options:
                raise BadVariant(f"{spec.name} has no option {key!r}; its options: {', '.join(spec.options) or 'none'}")
            sim = SIM_OPTIONS[key].apply(sim, SIM_OPTIONS[key].check(value, f"--{key.replace('_', '-')}"))
        sims.append(sim)
    suffix = ",".join(f"{k}={v:g}" for k, v in sorted(changed.items()))
    return replace(spec, name=f"{spec.name}@{suffix}", sim=sims[0], train_sim=sims[1])


def parse(name: str, get: Callable[[str], ExperimentSpec]) -> ExperimentSpec:
    """A registered experiment, or a variant written as NAME@key=value,key=value
    (the directory names that `run` gives experiments with changed options)."""
    base, _, text = name.partition("@")
    spec = get(base)
    if not text:
        return spec
    values = {}
    for item in text.split(","):
        key, eq, value = item.partition("=")
        if not eq or key not in spec.options:
            raise BadVariant(f"bad variant {item!r} in {name!r}; use key=value with key one of "
                             f"{', '.join(spec.options) or '(none: ' + base + ' has no options)'}")
        if key in values:
            raise BadVariant(f"{key} is given twice in {name!r}; give each option once")
        try:
            values[key] = float(value)
        except ValueError:
            raise BadVariant(f"bad value {value!r} for {key} in {name!r}; expected a number") from None
        SIM_OPTIONS[key].check(values[key], f"{key} in {name!r}")
    return variant(spec, **values)
