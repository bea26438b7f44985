"""The parameters of the DR/DV guidance law (gnc_meta.guidance.drdv), as frozen data.

Apart from the law itself so that the experiment registry, which names each experiment's
DR/DV, is built without importing torch.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DrdvConfig:
    """Parameters of the DR/DV law."""

    gravity_mps2: tuple[float, float, float] = (0.0, 0.0, -3.7114)  # nominal g (t_go and a_c)
    thrust_max_n: float = 15000.0  # converts thrust to the action scale
    use_true_mass: bool = True  # paper: true mass at episode start; False: nominal_mass_kg
    nominal_mass_kg: float = 2000.0
    gravity_in_command: bool = True  # False: a_c without the -g term (asteroid, REFERENCE)
    t_go_min_s: float = 1e-3  # floor on t_go, so a_c stays finite at touchdown
