"""Experiment 3: Mars landing guided by four Doppler radar altimeters over a DTM
(paper: 'Experiment 3: Mars Landing using Radar Altimeter Observations'), its
target-pointing variation, and the variants beyond the paper's tables.

The policy observes only the four beams' slant ranges and Doppler closing speeds
(8 values); the ranges come from the paper's fast plane-stack model over the DTM
(gnc_meta.sim.heightfield), errors included. The DTM is the project's default
terrain (gnc_meta.world.dtm.DefaultTerrain; the paper's HiRISE map is not available):
DTM frame target (4000, 4000, 400) m, 76.7 m above the ground under it (323.3 m, the authors'
map, REFERENCE), on the flank of a 350 m hill (the paper: "50 m above the top of a hill at 350 m").
"""

from __future__ import annotations

from dataclasses import replace

from gnc_meta.experiments.base import ExperimentSpec, paper_tables
from gnc_meta.sim.sensors import RADAR_FOUR, AltimeterSpec, PointingLaw
from gnc_meta.sim.spec import GlideslopeConstraint, InitialConditions, LanderSpec, box
from gnc_meta.sim.surfaces import HeightField

# The committed default terrain (data/dtm/README.md); gnc-meta dtm default writes it again.
TERRAIN_PATH = "data/dtm/exp3-default.npz"
TERRAIN_SHA256 = "ce57a531576b86bd31caf0a85b23f5ab785e2f6fd92253f3211ab46af48e629e"

# DTM-frame regions the map must cover: the deployment area plus the beams' footprints
# at the start (the widest: beams up to ~52 deg from the vertical, from ~2800 m).
EXP3_COVER = (500.0, 7500.0, 500.0, 7500.0)
POINTING_COVER = (3000.0, 5500.0, 3000.0, 5000.0)  # beams bracket the target from 1 km

# Paper / REFERENCE, Exp3: four beams at pi/8 about a boresight "averaged between the
# velocity vector and straight down", in the authors' version normalise(v_hat + (-0.25, 0, -1)).
EXP3_TERRAIN = HeightField(TERRAIN_PATH, TERRAIN_SHA256, target_m=(4000.0, 4000.0, 400.0), cover_m=EXP3_COVER)
EXP3_SENSOR = AltimeterSpec(beams=RADAR_FOUR, pointing=PointingLaw("velocity", (-0.25, 0.0, -1.0)),
                            surface=EXP3_TERRAIN, max_range_m=10_000.0)

# REFERENCE, Exp3 (the authors' choices): vx in [-70, -30] m/s, their glideslope constraint
# (the path ratio, GlideslopeConstraint's defaults; the cone reading is spec.CONE_READING);
# mass +-10 % of 2000 kg is the paper's U(1800, 2200) already.
EXP3_SIM = LanderSpec(
    initial=InitialConditions(velocity_mps=box((-70, -30), (-30, 30), (-90, -70))),
    observation=EXP3_SENSOR,
    glideslope_constraint=GlideslopeConstraint(),
)

# Beyond the paper: where the map's doubling seam lies and which random relief the generated map
# has (experiments/variants.py), to test their effects.
TERRAIN_OPTIONS = ("dtm_seam_x_m", "dtm_seed", "dtm_tilt_y", "dtm_tilt_x", "dtm_relief", "dtm_texture_seed")

EXP3 = ExperimentSpec(
    name="exp3",
    options=TERRAIN_OPTIONS,
    description="Mars landing from four Doppler radar altimeters over a DTM (fast plane-stack range model)",
    sim=EXP3_SIM,
    policies=("mlp", "gru1", "gru20", "gru120", "gru200"),
    reproduces="Experiment 3 tables (exp3_pos, exp3_vel); the altimeter table: gnc-meta altimeter-accuracy",
    train_episodes=90_000,  # REFERENCE: 90 000 episodes
    trim_chunks=True,  # retrained under issue 33 anyway: the faster update (TrainConfig.trim_chunks)
    paper=paper_tables(
        "Experiment 3",
        position_m={"mlp": (131, 101, 796), "gru1": (114, 95, 1359), "gru20": (78, 41, 390),
                    "gru120": (72, 40, 349), "gru200": (59, 42, 288)},
        velocity={"mlp": (48, 18, 145), "gru1": (37, 4, 67), "gru20": (26, 2, 39),
                  "gru120": (28, 2, 44), "gru200": (23, 4, 40)},
    ),
)

# Target pointing (REFERENCE, Exp3): boresight -r_hat, so the beams bracket the target;
# target 330 m high in the DTM frame; z = 1000 m, x in [0, 1000], y in [-500, 500],
# vx in [-30, -10], vy in [-30, 30], vz in [-50, -40]; no glideslope constraint.
POINTING_TERRAIN = replace(EXP3_TERRAIN, target_m=(4000.0, 4000.0, 330.0), cover_m=POINTING_COVER)
POINTING_CLEARANCE_M = 6.7  # REFERENCE: that target is 6.7 m above the ground under it (tests check)
POINTING_SIM = replace(
    EXP3_SIM,
    initial=InitialConditions(position_m=box((0, 1000), (-500, 500), (1000, 1000)),
                              velocity_mps=box((-30, -10), (-30, 30), (-50, -40))),
    observation=replace(EXP3_SENSOR, pointing=PointingLaw("target"), surface=POINTING_TERRAIN),
    glideslope_constraint=None,
)

EXP3_POINTING = ExperimentSpec(
    name="exp3-pointing",
    options=TERRAIN_OPTIONS,
    description="Experiment 3 with the radar beams pointed at the target (they bracket it)",
    sim=POINTING_SIM,
    policies=("mlp", "gru1", "gru20", "gru60", "gru120"),
    reproduces="Experiment 3 target-pointing tables (exp3p_pos, exp3p_vel)",
    train_episodes=60_000,  # REFERENCE: 60 000 episodes
    trim_chunks=True,
    paper=paper_tables(
        "Experiment 3 (Target Pointing)",
        position_m={"mlp": (3.3, 1.9, 108.6), "gru1": (3.3, 1.9, 108.6), "gru20": (0.3, 1.2, 116.0),
                    "gru60": (0.4, 1.5, 111.5), "gru120": (0.6, 1.6, 139.8)},
        velocity={"mlp": (4.92, 2.29, 84.16), "gru1": (5.75, 1.38, 69.80), "gru20": (1.61, 0.60, 64.84),
                  "gru60": (2.00, 0.92, 53.73), "gru120": (2.23, 0.94, 57.47)},
    ),
)

# The paper's "landing site further to the south (bottom of DTM)", where "performance
# degrades" (no table): 3 km south of the main site, over the default map's smoother south;
# the target as high above the local ground as at the main site (6.7 m).
SOUTH_GROUND_M = 162.3  # default terrain at (4000, 1000) m (tests/test_terrain.py checks it)
SOUTH_TERRAIN = replace(POINTING_TERRAIN, target_m=(4000.0, 1000.0, SOUTH_GROUND_M + POINTING_CLEARANCE_M),
                        cover_m=(3000.0, 5500.0, 0.0, 2000.0))
EXP3_POINTING_SOUTH = ExperimentSpec(
    name="exp3-pointing-south",
    options=TERRAIN_OPTIONS,
    description="Experiment 3 target pointing at a site 3 km south, over smoother terrain (paper text, no table)",
    sim=replace(POINTING_SIM, observation=replace(POINTING_SIM.observation, surface=SOUTH_TERRAIN)),
    policies=("mlp", "gru20", "gru60"),
    reproduces="none (the paper says only that performance degrades at a southern site)",
    train_episodes=60_000,
    trim_chunks=True,
)


def with_exact_altimeter(spec: ExperimentSpec, name: str, policies: tuple[str, ...]) -> ExperimentSpec:
    """`spec` with the exact ray cast in place of the fast model, in training and test."""
    sensor = spec.sim.observation
    exact = replace(sensor, surface=replace(sensor.surface, model="exact"))
    return replace(spec, name=name, sim=replace(spec.sim, observation=exact), policies=policies, paper=None,
                   description=f"{spec.description}, ranges from the exact ray cast (beyond the paper)",
                   reproduces="none: tests the paper's explanation that the fast model's errors caused "
                              "the poor exp3 results")


# Beyond the paper: the rows whose poor results the paper blames on the fast model's errors.
EXP3_EXACT = with_exact_altimeter(EXP3, "exp3-exact", ("gru200",))
EXP3_POINTING_EXACT = with_exact_altimeter(EXP3_POINTING, "exp3-pointing-exact", ("gru60",))

EXPERIMENTS = (EXP3, EXP3_POINTING, EXP3_POINTING_SOUTH, EXP3_EXACT, EXP3_POINTING_EXACT)
