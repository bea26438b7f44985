"""What evolves during an episode (`LanderState`) apart from what an episode draws
at its start (`EpisodeParams`), batch first.

`EpisodeParams` is the ONE list of per-episode parameters: its fields marked with
`draw(...)` drive the simulator (`LanderSim.sample_rows`), the columns of
episodes.csv.gz (`gnc_meta.evaluation.run_episodes`) and the keys of the
Gymnasium `reset(options={"initial_state": {...}})` (`gnc_meta.envs`). Adding a
per-episode draw is one field here (and its sampling in `LanderSim.sample_rows`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import torch

from gnc_meta.sim.spec import LanderSpec


def draw(key: str, column: str, shape: tuple[int, ...], unit: str, doc: str, asteroid: bool = False):
    """A per-episode draw: `key` names it in reset options, `column` in episodes.csv.gz
    (per-axis draws get _x, _y, _z); `asteroid`: drawn only with asteroid dynamics."""
    return field(metadata={"key": key, "column": column, "shape": shape, "unit": unit, "doc": doc,
                           "asteroid": asteroid})


@dataclass
class EpisodeParams:
    """Every per-episode draw (fixed during the episode), one row per episode."""

    r0: torch.Tensor = draw("r", "r0", (3,), "m", "initial position, target-centred frame")  # (N, 3)
    v0: torch.Tensor = draw("v", "v0", (3,), "m/s", "initial velocity")  # (N, 3)
    env_accel: torch.Tensor = draw("env_accel", "env_accel", (3,), "m/s^2",
                                   "a_env + gravity (asteroid: + SRP)")  # (N, 3)
    thrust_scale: torch.Tensor = draw("thrust_scale", "thrust_scale", (3,), "1",
                                      "engine-failure multiplier per axis (1 = healthy)")  # (N, 3)
    bias_r: torch.Tensor = draw("bias_r", "bias_r", (3,), "1", "estimate bias p_r of experiment 4")  # (N, 3)
    bias_v: torch.Tensor = draw("bias_v", "bias_v", (3,), "1", "estimate bias p_v")  # (N, 3)
    omega: torch.Tensor = draw("omega", "omega", (3,), "rad/s", "asteroid rotation", asteroid=True)  # (N, 3)
    mass0: torch.Tensor = draw("m", "mass0_kg", (), "kg", "initial lander mass")  # (N,)
    asteroid_mass_kg: torch.Tensor = draw("asteroid_mass_kg", "asteroid_mass_kg", (), "kg",
                                          "asteroid mass", asteroid=True)  # (N,)
    # Derived from the draws (not a draw): the shaping field's speed v_o, |v0| unless the spec fixes it.
    shaping_speed: torch.Tensor = field(default=None)  # (N,) [m/s]


@dataclass
class LanderState:
    """What the dynamics advance, one row per episode."""

    r: torch.Tensor  # (N, 3) [m] position, target-centred frame
    v: torch.Tensor  # (N, 3) [m/s]
    m: torch.Tensor  # (N,) [kg]
    t: torch.Tensor  # (N,) [s]
    range_min: torch.Tensor  # (N,) [m] running minimum of |r| (divergence test)

    @classmethod
    def initial(cls, params: EpisodeParams) -> "LanderState":
        """The state at the start of the episodes of `params`."""
        r0 = params.r0
        return cls(r=r0.clone(), v=params.v0.clone(), m=params.mass0.clone(),
                   t=torch.zeros_like(params.mass0), range_min=r0.norm(dim=-1))


class NavEstimate(NamedTuple):
    """The navigation system's estimate of the state (biased in experiment 4)."""

    r: torch.Tensor  # (N, 3) [m]
    v: torch.Tensor  # (N, 3) [m/s]


def derive(params: EpisodeParams, spec: LanderSpec) -> EpisodeParams:
    """`params` with what follows from the draws filled in (the shaping speed), in place."""
    fixed = spec.shaping.v0_mps
    params.shaping_speed = (params.v0.norm(dim=-1) if fixed is None
                            else torch.full(params.mass0.shape, fixed, dtype=params.mass0.dtype,
                                            device=params.mass0.device))
    return params


def draws(spec: LanderSpec) -> list[dataclasses.Field]:
    """The per-episode draws of `spec`, in the order of the episodes.csv.gz columns."""
    return [f for f in dataclasses.fields(EpisodeParams)
            if f.metadata and (spec.asteroid is not None or not f.metadata["asteroid"])]


ALL_DRAWS: dict[str, dataclasses.Field] = {
    f.metadata["key"]: f for f in dataclasses.fields(EpisodeParams) if f.metadata}


def columns(f: dataclasses.Field) -> list[str]:
    """The episodes.csv.gz columns of a draw."""
    name = f.metadata["column"]
    return [f"{name}_{axis}" for axis in "xyz"] if f.metadata["shape"] else [name]


def initial_state_of(row: Mapping[str, Any], spec: LanderSpec) -> dict[str, Any]:
    """The reset(options={"initial_state": ...}) that replays one row of episodes.csv.gz."""
    state = {}
    for f in draws(spec):
        values = [row[c] for c in columns(f)]
        state[f.metadata["key"]] = values if f.metadata["shape"] else values[0]
    return state


def select(container, index):
    """The same dataclass with every tensor field indexed (nested dataclasses too)."""
    return type(container)(**{f.name: _index(getattr(container, f.name), index)
                              for f in dataclasses.fields(container)})


def _index(value, index):
    if dataclasses.is_dataclass(value):
        return select(value, index)
    return value[index]


def assign(container, mask: torch.Tensor, other) -> None:
    """container[mask] = other, field by field, in place."""
    for f in dataclasses.fields(container):
        mine, theirs = getattr(container, f.name), getattr(other, f.name)
        if dataclasses.is_dataclass(mine):
            assign(mine, mask, theirs)
        else:
            mine[mask] = theirs
