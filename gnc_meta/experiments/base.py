"""ExperimentSpec: one paper experiment = simulator parameters + the paper's numbers."""

from __future__ import annotations

from dataclasses import dataclass, field

from gnc_meta.guidance.drdv_config import DrdvConfig
from gnc_meta.sim.sensors import POLICY_OBSERVATION
from gnc_meta.sim.spec import LanderSpec


@dataclass(frozen=True)
class Stat:
    """mean, sigma, max of a terminal norm, as printed in the paper."""

    mean: float
    sigma: float
    max: float


@dataclass(frozen=True)
class PaperTables:
    """The paper's two tables for one experiment, keyed by our policy names."""

    position_caption: str
    velocity_caption: str
    position_m: dict[str, Stat]
    velocity: dict[str, Stat]  # in `velocity_unit`
    velocity_unit: str = "m/s"  # the paper prints asteroid velocities in cm/s
    labels: dict[str, str] = field(default_factory=dict)  # the paper's row names


def paper_tables(title: str, position_m: dict[str, tuple[float, float, float]],
                 velocity: dict[str, tuple[float, float, float]], velocity_unit: str = "m/s",
                 labels: dict[str, str] | None = None) -> PaperTables:
    """The paper's usual pair, "TITLE: Norm of Terminal Position (m)" and "... Velocity (unit)",
    from (mean, sigma, max) triples keyed by policy name."""
    return PaperTables(
        position_caption=f"{title}: Norm of Terminal Position (m)",
        velocity_caption=f"{title}: Norm of Terminal Velocity ({velocity_unit})",
        position_m={name: Stat(*row) for name, row in position_m.items()},
        velocity={name: Stat(*row) for name, row in velocity.items()},
        velocity_unit=velocity_unit, labels=labels or {})


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    description: str
    sim: LanderSpec  # the environment the test tables use
    policies: tuple[str, ...]  # the rows of the paper's tables, in order
    paper: PaperTables | None = None
    reproduces: str = ""  # which paper tables, in words
    train_sim: LanderSpec | None = None  # None: train on `sim`
    train_episodes: int = 30_000  # paper's budget (REFERENCE)
    drdv: DrdvConfig | None = None  # None: DR/DV is not a baseline here
    options: tuple[str, ...] = ()  # physics options a variant may change (experiments/variants.py)
    # The critic in training (TrainConfig.critic_input, critic_recurrent): the policy's observation
    # or a named set of ground-truth features (sim.sensors.PRIVILEGED_FEATURES); GRU or not (None:
    # as the policy). The paper is silent; the policy alone is deployed, so tests never need it.
    critic_input: str = POLICY_OBSERVATION
    critic_recurrent: bool | None = None
    # Train on chunks cut to the steps their episodes ran (TrainConfig.trim_chunks): faster, and
    # equal to float tolerance. Off where committed rows were trained without it.
    trim_chunks: bool = False
    # The test modes its tables report (tables.TEST_MODES): the paper's deterministic mean, and
    # "noise", the policy's exploration noise (exp6: REFERENCE asks for both).
    test_modes: tuple[str, ...] = ("deterministic",)

    @property
    def training_sim(self) -> LanderSpec:
        return self.train_sim or self.sim

    @property
    def velocity_unit(self) -> str:
        """The tables' velocity unit: the paper's; where it has no table, its choice for the body
        (cm/s on an asteroid, m/s on Mars), so that a variant reads like its paper experiment."""
        if self.paper:
            return self.paper.velocity_unit
        return "cm/s" if self.sim.asteroid else "m/s"


def drdv_for(sim: LanderSpec) -> DrdvConfig:
    """DR/DV with the nominal gravity and thrust limit of `sim` (paper: true mass at start)."""
    return DrdvConfig(gravity_mps2=sim.gravity_mps2, thrust_max_n=sim.vehicle.thrust_max_n,
                      nominal_mass_kg=sim.vehicle.nominal_wet_mass_kg)
