"""Mars powered descent experiments (paper: 'Mars Landing Environment', Experiments 1, 2, 4).

Each experiment changes a few fields of the nominal `LanderSpec`; the paper's
printed tables sit beside each spec.
"""

from __future__ import annotations

from dataclasses import replace

from gnc_meta.experiments.base import ExperimentSpec, PaperTables, Stat, drdv_for, paper_tables
from gnc_meta.sim.spec import EngineFailure, EstimateBias, LanderSpec, VehicleSpec, box

NOMINAL = LanderSpec()

MARS = ExperimentSpec(
    name="mars",
    options=("physics",),  # its reference rows were printed on the authors' physics (REFERENCE)
    description="Nominal Mars landing: a_env U(-0.2, 0.2) m/s^2, mass U(1800, 2200) kg",
    sim=NOMINAL,
    policies=("drdv", "mlp", "gru60"),
    reproduces="no paper table; the authors' implementation printed DR/DV and GRU-60 rows",
    drdv=drdv_for(NOMINAL),
    # Not in the paper: the numbers the authors' implementation printed (REFERENCE.md).
    paper=PaperTables(
        position_caption="Nominal Mars: Norm of Terminal Position (m) (reference: the authors' implementation)",
        velocity_caption="Nominal Mars: Norm of Terminal Velocity (m/s) (reference: the authors' implementation)",
        position_m={"drdv": Stat(0.0, 0.0, 0.1), "gru60": Stat(0.3, 0.2, 1.3)},
        velocity={"drdv": Stat(0.524, 0.243, 1.003), "gru60": Stat(1.222, 0.073, 1.566)},
    ),
)

# Experiment 1: T_max raised to 24 000 N; with p = 0.5 the x or y thrust is
# divided by 2.5 and z by 1.5 (tables); the paper trained with 2 / 1.5.
EXP1_TEST = replace(NOMINAL, vehicle=VehicleSpec(thrust_max_n=24000.0),
                    engine_failure=EngineFailure(probability=0.5, lateral_factor=2.5, vertical_factor=1.5))
EXP1 = ExperimentSpec(
    name="exp1",
    options=("lateral_factor", "vertical_factor", "failure_prob", "thrust_min", "physics"),
    description="Mars landing with engine failure (p = 0.5; lateral / 2.5, vertical / 1.5)",
    sim=EXP1_TEST,
    train_sim=replace(EXP1_TEST, engine_failure=replace(EXP1_TEST.engine_failure, lateral_factor=2.0)),
    policies=("drdv", "mlp", "gru1", "gru20", "gru60"),
    reproduces="Experiment 1 tables (exp1_pos, exp1_vel)",
    drdv=drdv_for(EXP1_TEST),
    paper=paper_tables(
        "Experiment 1",
        position_m={"drdv": (144.9, 227.5, 1322.9), "mlp": (0.7, 0.3, 2.2),
                    "gru1": (0.9, 6.4, 511.2), "gru20": (0.3, 0.2, 1.2),
                    "gru60": (0.3, 0.2, 1.3)},
        velocity={"drdv": (19.51, 19.90, 63.13), "mlp": (1.00, 0.62, 4.76),
                  "gru1": (0.96, 0.74, 42.88), "gru20": (0.98, 0.06, 1.15),
                  "gru60": (1.00, 0.06, 1.16)},
    ),
)

# Experiment 2: Isp / 6 (225 / 6 = 37.5 s), wet / dry 2000 / 200 kg.
EXP2_SIM = replace(NOMINAL, vehicle=VehicleSpec(isp_s=225.0 / 6.0))
EXP2 = ExperimentSpec(
    name="exp2",
    options=("isp", "physics"),
    description="Mars landing with high mass variation (Isp / 6, wet/dry 2000/200 kg)",
    sim=EXP2_SIM,
    policies=("drdv", "mlp", "gru1", "gru20", "gru60"),
    reproduces="Experiment 2 tables (exp2_pos, exp2_vel)",
    drdv=drdv_for(EXP2_SIM),
    paper=paper_tables(
        "Experiment 2",
        position_m={"drdv": (0.4, 1.5, 19.6), "mlp": (0.7, 0.2, 3.7),
                    "gru1": (0.4, 0.1, 0.8), "gru20": (0.6, 0.1, 1.0),
                    "gru60": (0.6, 0.2, 1.1)},
        velocity={"drdv": (0.63, 0.96, 5.39), "mlp": (0.92, 0.26, 5.25),
                  "gru1": (0.98, 0.42, 6.48), "gru20": (1.17, 0.07, 1.36),
                  "gru60": (1.06, 0.05, 1.21)},
    ),
)

# Experiment 4: o_r = r + p_r |r|, o_v = v + p_v |v|, p ~ U(-0.1, 0.1) per episode.
EXP4_SIM = replace(NOMINAL, bias=EstimateBias(position=box((-0.1, 0.1), (-0.1, 0.1), (-0.1, 0.1)),
                                              velocity=box((-0.1, 0.1), (-0.1, 0.1), (-0.1, 0.1))))
EXP4 = ExperimentSpec(
    name="exp4",
    options=("bias", "physics"),
    description="Mars landing with state-estimate bias (p_r, p_v ~ U(-0.1, 0.1) per axis)",
    sim=EXP4_SIM,
    policies=("drdv", "mlp", "gru1", "gru20", "gru60"),
    reproduces="Experiment 4 tables (exp4_pos, exp4_vel)",
    drdv=drdv_for(EXP4_SIM),
    paper=paper_tables(
        "Experiment 4",
        position_m={"drdv": (0.1, 1.7, 75.7), "mlp": (0.9, 0.3, 3.3),
                    "gru1": (0.6, 0.7, 59.6), "gru20": (0.6, 1.9, 183.8),
                    "gru60": (0.5, 0.4, 5.5)},
        velocity={"drdv": (0.48, 0.93, 20.14), "mlp": (1.11, 0.11, 1.48),
                  "gru1": (1.11, 0.24, 22.39), "gru20": (1.40, 0.25, 22.26),
                  "gru60": (1.31, 0.12, 1.69)},
        labels={"mlp": "MLP"},
    ),
)

# Beyond the paper's tables: "we did perform a variation of this experiment in the Mars
# landing environment where the acceleration due to gravity was randomly drawn between
# -4 and 4 m/s^2 at the start of each episode" (Experiment 5 text). We draw g_z per
# episode; DR/DV keeps the nominal Mars g.
MARS_GRAVITY_SIM = replace(NOMINAL, gravity_z_mps2=box((-4.0, 4.0)))
MARS_GRAVITY = ExperimentSpec(
    name="mars-gravity",
    description="Mars landing with gravity g_z ~ U(-4, 4) m/s^2 per episode (paper text, no table)",
    sim=MARS_GRAVITY_SIM,
    policies=("drdv", "mlp", "gru1", "gru20", "gru60"),
    reproduces="none (the paper reports only that recurrent policies with >= 20 unroll steps landed consistently)",
    drdv=drdv_for(NOMINAL),
)


# The authors' implementation trained on a slightly different Mars distribution (REFERENCE,
# "Conflicts"): Isp 210 s (exp2: 210 / 6), exp1's thrust 4 000 to 24 000 N, lateral disturbance
# U(-0.186, 0.186) m/s^2 and the vertical within +-5 % of g (+-0.186), initial mass within +-5 %
# of 2 000 kg. Not a paper experiment: scripts/ablate.py --authors-training trains on it (the
# tests stay the paper's) to see whether it explains the exp1 corner (docs/findings.md).
AUTHORS_ISP_S = 210.0
AUTHORS_EXP1_THRUST_MIN_N = 4000.0
AUTHORS_DISTURBANCE_MPS2 = 0.186
AUTHORS_MASS_FRACTION = 0.05


def authors_training_sim(sim: LanderSpec) -> LanderSpec:
    """`sim` with the authors' training distribution (Isp scaled by 210 / 225, so exp2's
    Isp / 6 stays a sixth; T_min 4 000 N where T_max is exp1's 24 000 N)."""
    vehicle = replace(sim.vehicle, isp_s=sim.vehicle.isp_s * AUTHORS_ISP_S / 225.0)
    if sim.vehicle.thrust_max_n == 24000.0:
        vehicle = replace(vehicle, thrust_min_n=AUTHORS_EXP1_THRUST_MIN_N)
    d, m = AUTHORS_DISTURBANCE_MPS2, sim.vehicle.nominal_wet_mass_kg
    return replace(sim, vehicle=vehicle, disturbance_mps2=box((-d, d), (-d, d), (-d, d)),
                   initial=replace(sim.initial, mass_kg=box((m * (1 - AUTHORS_MASS_FRACTION),
                                                             m * (1 + AUTHORS_MASS_FRACTION)))))
