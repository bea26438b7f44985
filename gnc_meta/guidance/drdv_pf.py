"""`drdv-pf`: DR/DV guidance flown on a particle filter's estimate of (r, v), the filter fed by
the altimeter or LIDAR readings that the learned policies observe (the observation vector).

What the controller uses of an `Observation`: the readings (`vector`), the initial mass (DR/DV
is given it), and the lander's attitude, i.e. its beam directions, which the pointing law
makes from the true state (a star tracker and gyros know them). The true position and
velocity are read once, at the first step, only to draw the prior about them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from gnc_meta.guidance.base import Controller
from gnc_meta.guidance.drdv import DrdvController
from gnc_meta.guidance.drdv_config import DrdvConfig
from gnc_meta.guidance.filter_config import FilterConfig
from gnc_meta.guidance.particle_filter import ParticleFilter, Particles
from gnc_meta.sim.lander import Observation
from gnc_meta.sim.sensors import beam_directions
from gnc_meta.sim.spec import LanderSpec


@dataclass(frozen=True)
class DrdvPfConfig:
    """What the row's manifest records: the guidance law and the filter."""

    drdv: DrdvConfig
    filter: FilterConfig


@dataclass
class PfState:
    """The controller's state for the N running episodes."""

    belief: Particles
    thrust: torch.Tensor  # (N, 3) [N] the nominal thrust of the last action (the next propagation's)
    r_hat: torch.Tensor  # (N, 3) the estimate DR/DV flew on at the last step
    v_hat: torch.Tensor  # (N, 3)


class DrdvPfController(Controller):
    name = "drdv-pf"

    def __init__(self, spec: LanderSpec, drdv: DrdvConfig, filter_config: FilterConfig):
        self.config = DrdvPfConfig(drdv, filter_config)
        self.guidance = DrdvController(drdv)
        self.filter = ParticleFilter(spec, filter_config)
        self.sensor = spec.observation

    def act(self, obs: Observation, state: PfState | None):
        pf = self.filter
        directions = beam_directions(self.sensor, obs.position, obs.velocity)  # the known attitude
        if state is None:  # the first step: the prior, then this step's readings
            belief = pf.initial(obs.position.double(), obs.velocity.double(), obs.initial_mass.double())
        else:
            belief = pf.propagate(state.belief, state.thrust)
        belief = pf.update(belief, obs.vector.double(), directions.double())
        r_hat, v_hat = pf.estimate(belief)
        belief = pf.resample(belief)
        action, _ = self.guidance.act(dataclasses.replace(obs, position=r_hat, velocity=v_hat), None)
        return action, PfState(belief, pf.thrust(action), r_hat, v_hat)

    def keep(self, state: PfState | None, mask: torch.Tensor) -> PfState | None:
        if state is None:
            return None
        index = mask.nonzero().squeeze(1)
        return PfState(state.belief.select(index), state.thrust[index], state.r_hat[index], state.v_hat[index])

    @staticmethod
    def navigation_estimate(state: PfState) -> tuple[torch.Tensor, torch.Tensor]:
        """(r_hat, v_hat) (N, 3) the estimate the last action was computed from."""
        return state.r_hat, state.v_hat
