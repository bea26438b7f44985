"""The controller interface shared by DR/DV and the learned policies.

Evaluation and training drive every controller the same way:

    state = controller.initial_state(n)
    action, state = controller.act(observation, state)
    state = controller.keep(state, mask)      # drop finished episodes

so the evaluator never branches on the kind of controller.
"""

from __future__ import annotations

from typing import Any

import torch

from gnc_meta.sim.lander import Observation


class Controller:
    """Base class: a memoryless controller (state is None)."""

    name = "controller"

    def initial_state(self, n: int) -> Any:
        return None

    def act(self, obs: Observation, state: Any) -> tuple[torch.Tensor, Any]:
        raise NotImplementedError

    def keep(self, state: Any, mask: torch.Tensor) -> Any:
        """State of the rows where mask is True. Recurrent state is (layers, N, H)."""
        if state is None:
            return None
        return state[:, mask]
