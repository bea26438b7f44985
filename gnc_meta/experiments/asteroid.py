"""Asteroid landing experiments (paper: 'Asteroid Landing Environment', Experiment 5) and
the DR/DV baseline under ideal conditions (paper Table 'DR/DV Baseline Performance')."""

from __future__ import annotations

from dataclasses import replace

from gnc_meta.experiments.base import ExperimentSpec, PaperTables, Stat, paper_tables
from gnc_meta.guidance.drdv_config import DrdvConfig
from gnc_meta.sim.sensors import StateFeatures
from gnc_meta.sim.spec import (AsteroidSpec, IntegrationSpec, LanderSpec, PulsedThrust, RewardSpec, ShapingField,
                               SphericalInitialConditions, TerminationSpec, VehicleSpec, box)

ZERO3 = box((0, 0), (0, 0), (0, 0))

# Paper: Isp 225 s, g_ref 9.8, nominal wet mass 500 kg, 2 N pulsed thrusters per axis,
# RK4 at 2 s with a 6 s navigation period; shaping tau1 = 250 s, v_o = 0.5 m/s,
# alpha = -1 (REFERENCE: the tracking coefficient is a penalty), no glideslope;
# landing limits 1 m and 0.2 m/s; REFERENCE: effort -0.01 |T| / 2 N, 5000 s limit.
ASTEROID_SIM = LanderSpec(
    gravity_mps2=(0.0, 0.0, 0.0),  # gravity comes from the asteroid model
    vehicle=VehicleSpec(thrust_min_n=0.0, thrust_max_n=2.0, isp_s=225.0, g_ref_mps2=9.8,
                        dry_mass_kg=400.0,  # not in the paper; a landing burns < 10 kg
                        nominal_wet_mass_kg=500.0),
    initial=SphericalInitialConditions(),
    disturbance_mps2=ZERO3,
    asteroid=AsteroidSpec(),
    pulsed=PulsedThrust(thrust_n=2.0),
    observation=StateFeatures(altitude=False),
    shaping=ShapingField(tau1_s=250.0, piecewise=False, v0_mps=0.5),
    reward=RewardSpec(alpha=-1.0, beta=-0.01, bias=0.01, bonus=10.0, r_lim_m=1.0, v_lim_mps=0.2,
                      glideslope_min_deg=None, effort_scale_n=2.0,
                      glideslope="velocity"),  # no glideslope condition; the statistic needs no path
    termination=TerminationSpec(time_limit_s=5000.0, divergence_m=500.0),
    integration=IntegrationSpec(dt_s=2.0, nav_period_s=6.0),
)

# DR/DV for the asteroid (REFERENCE): the same quartic with a *nominal* gravity that
# is tuned (`gnc-meta tune-drdv`; the authors used 0.01 m/s^2), a_c without a gravity
# term, thrust pulsed like the policy's. The tuned value, once saved, replaces this default.
ASTEROID_DRDV = DrdvConfig(gravity_mps2=(0.0, 0.0, -0.01), thrust_max_n=2.0, gravity_in_command=False,
                           nominal_mass_kg=500.0)

ASTEROID = ExperimentSpec(
    name="asteroid",
    description="Asteroid landing, ideal conditions (no rotation, no SRP; asteroid mass as in exp5)",
    sim=replace(ASTEROID_SIM, asteroid=replace(AsteroidSpec(), rotation_radps=ZERO3, srp_mps2=ZERO3)),
    policies=("drdv",),
    reproduces="DR/DV baseline table (drdv_base)",
    drdv=ASTEROID_DRDV,
    paper=PaperTables(
        position_caption="DR/DV Baseline Performance, Asteroid Environment: Position (m)",
        velocity_caption="DR/DV Baseline Performance, Asteroid Environment: Velocity (cm/s)",
        position_m={"drdv": Stat(0.1, 0.0, 0.6)},
        velocity={"drdv": Stat(10.8, 7.1, 37.8)},
        velocity_unit="cm/s",
    ),
)

EXP5 = ExperimentSpec(
    name="exp5",
    options=("rotation", "srp"),
    description="Asteroid landing with unknown dynamics (rotation, SRP, asteroid mass drawn per episode)",
    sim=ASTEROID_SIM,
    policies=("drdv", "mlp", "gru1", "gru20", "gru60"),
    reproduces="Experiment 5 tables (exp5_pos, exp5_vel)",
    drdv=ASTEROID_DRDV,
    paper=paper_tables(
        "Experiment 5",
        position_m={"drdv": (0.3, 1.9, 44.0), "mlp": (0.1, 0.0, 0.3), "gru1": (0.1, 0.1, 0.5),
                    "gru20": (0.1, 0.1, 0.5), "gru60": (0.1, 0.1, 0.6)},
        velocity={"drdv": (7.5, 7.6, 85.7), "mlp": (2.1, 0.7, 5.1), "gru1": (2.6, 0.8, 16.9),
                  "gru20": (2.5, 0.9, 7.2), "gru60": (2.5, 0.9, 7.9)},
        velocity_unit="cm/s",
    ),
)
