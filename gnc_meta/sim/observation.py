"""The observation as an extension point: `make_observer(spec)` turns the spec's
`observation` (gnc_meta.sim.sensors) into a pure function

    observer(state: LanderState, params: EpisodeParams, nav: NavEstimate) -> (N, dim)

and `spec.obs_dim` is that spec's `dim`. A new sensor is a spec class in
gnc_meta/sim/sensors.py (with a `dim`) and one entry in `OBSERVERS`.
"""

from __future__ import annotations

from typing import Callable

import torch

from gnc_meta.sim.casters import make_surface
from gnc_meta.sim.sensors import PRIVILEGED_FEATURES, AltimeterSpec, StateFeatures, altimeter_readings
from gnc_meta.sim.shaping import target_velocity
from gnc_meta.sim.spec import LanderSpec
from gnc_meta.sim.state import EpisodeParams, LanderState, NavEstimate

Observer = Callable[[LanderState, EpisodeParams, NavEstimate], torch.Tensor]


def shaping_features(features: StateFeatures, shaping, r: torch.Tensor, v: torch.Tensor,
                     shaping_speed: torch.Tensor) -> torch.Tensor:
    """[v - v_targ, z, t_go] (without z if not `features.altitude`) of positions r, velocities v."""
    v_targ, t_go = target_velocity(r, v, shaping_speed, shaping)
    parts = [v - v_targ, r[:, 2:3], t_go.unsqueeze(-1)]
    if not features.altitude:
        del parts[1]
    return torch.cat(parts, dim=-1)


def state_features(spec: LanderSpec) -> Observer:
    """Paper Eq. (obs) [v - v_targ, z, t_go] (Mars) or Eq. (aobs) [v - v_targ, t_go] (asteroid),
    from the navigation estimate."""
    features, shaping = spec.observation, spec.shaping

    def observe(state: LanderState, params: EpisodeParams, nav: NavEstimate) -> torch.Tensor:
        return shaping_features(features, shaping, nav.r, nav.v, params.shaping_speed)

    return observe


def altimeter(spec: LanderSpec) -> Observer:
    """Beam ranges and Doppler closing speeds on the spec's surface, from the true state."""
    sensor = spec.observation
    surface = make_surface(sensor.surface)
    if sensor.doppler == "radial" and getattr(surface, "centre", None) is None:
        raise ValueError(f"the radial Doppler reading needs a surface with a centre (a shape model), "
                         f"not {type(sensor.surface).__name__}")

    def observe(state: LanderState, params: EpisodeParams, nav: NavEstimate) -> torch.Tensor:
        return altimeter_readings(sensor, surface, state.r, state.v)

    return observe


OBSERVERS: dict[type, Callable[[LanderSpec], Observer]] = {
    StateFeatures: state_features,
    AltimeterSpec: altimeter,
}


def privileged_observer(spec: LanderSpec, name: str) -> Observer:
    """The privileged feature set `name` (PRIVILEGED_FEATURES) from the *true* state: what a
    critic may see in training (and the Gymnasium env's info), never the deployed policy."""
    features, shaping = PRIVILEGED_FEATURES[name], spec.shaping

    def observe(state: LanderState, params: EpisodeParams, nav: NavEstimate) -> torch.Tensor:
        return shaping_features(features, shaping, state.r, state.v, params.shaping_speed)

    return observe


def make_observer(spec: LanderSpec) -> Observer:
    """The observation function of `spec` (one per simulator)."""
    try:
        factory = OBSERVERS[type(spec.observation)]
    except KeyError:
        raise TypeError(f"no observer for {type(spec.observation).__name__}; "
                        f"known: {[t.__name__ for t in OBSERVERS]}") from None
    return factory(spec)
