"""The registry of experiments: one `ExperimentSpec` per paper experiment."""

from __future__ import annotations

from gnc_meta.common.errors import UserError
from gnc_meta.experiments.asteroid import ASTEROID, EXP5
from gnc_meta.experiments.base import ExperimentSpec, PaperTables, Stat
from gnc_meta.experiments.exp3 import EXPERIMENTS as EXP3_EXPERIMENTS
from gnc_meta.experiments.exp6 import EXP6, EXP6_AUTHORS, EXP6_RADAR
from gnc_meta.experiments.mars import EXP1, EXP2, EXP4, MARS, MARS_GRAVITY

REGISTRY: dict[str, ExperimentSpec] = {
    spec.name: spec for spec in (MARS, EXP1, EXP2, EXP4, MARS_GRAVITY, ASTEROID, EXP5)}
REGISTRY.update({spec.name: spec for spec in (EXP6, EXP6_RADAR, EXP6_AUTHORS)})
REGISTRY.update({spec.name: spec for spec in EXP3_EXPERIMENTS})  # exp3, exp3-pointing, ... (experiments/exp3.py)


class UnknownExperiment(UserError, ValueError):
    pass


def get(name: str) -> ExperimentSpec:
    """The experiment called `name`; the error lists the valid names."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise UnknownExperiment(
            f"unknown experiment {name!r}; valid experiments: {', '.join(REGISTRY)}") from None


def get_variant(name: str) -> ExperimentSpec:
    """`get`, also accepting variants NAME@key=value,... (experiments/variants.py)."""
    from gnc_meta.experiments import variants

    return variants.parse(name, get)


__all__ = ["REGISTRY", "ExperimentSpec", "PaperTables", "Stat", "UnknownExperiment", "get", "get_variant"]
