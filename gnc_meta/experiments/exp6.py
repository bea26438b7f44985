"""Experiment 6 (paper: 'Experiment 6: Asteroid Landing using Doppler LIDAR altimeter
readings'): the exp5 asteroid, observed only through five LIDAR beams cast on the real
Bennu shape model (gnc_meta.sim.mesh).

Paper: polar angle of the initial position reduced to <= 22.5 deg, rotation in
[-1e-5, 1e-5] rad/s, everything else as in exp5; one beam along the body -z axis and four
at 12 deg from it, the body turned each step so that -z is along the velocity; the
observation is the 5 ranges and 5 Doppler closing speeds (R^10). REFERENCE: a miss reads
2000 m and Doppler 0; 60,000 training episodes. No DR/DV row: the paper compares none with
sensor-output observations.

Shape model: the paper down-samples a 1 m model of RQ36 (Bennu) to 5 m. The finest public
model we have is the OSIRIS-REx SPC v20 global model at 12.58 m (data/shapes/PROVENANCE.md);
exp6 uses it. `exp6-radar` (beyond the paper) flies the same problem over the Nolan et al.
(2013) radar model at about 25 m, to show how much the shape model's resolution matters.
"""

from __future__ import annotations

from dataclasses import replace

from gnc_meta.experiments.asteroid import ASTEROID_SIM
from gnc_meta.experiments.base import ExperimentSpec, paper_tables
from gnc_meta.experiments.variants import variant
from gnc_meta.sim.surfaces import MeshSurface
from gnc_meta.sim.sensors import LIDAR_FIVE, AltimeterSpec, PointingLaw
from gnc_meta.sim.spec import box

# data/shapes/PROVENANCE.md: the committed files, their units and sha256.
BENNU_SPC = MeshSurface(path="data/shapes/g_12580mm_spc_obj_0000n00000_v020_noComments.obj",
                        sha256="a9f314678174a0079edbbeae21e996d475a122bf36520ba6f3bef1916707decf",
                        units="km", mean_radius_m=244.9)
BENNU_RADAR = MeshSurface(path="data/shapes/101955bennu.tab",
                          sha256="d882ff65da7900e95b506f701a635dfcf82344bb132a1558f8b30d0242bfbff8",
                          units="km", mean_radius_m=244.7)

LIDAR_MAX_RANGE_M = 2000.0  # REFERENCE, Exp6: what a beam that misses reads


def lidar(surface: MeshSurface) -> AltimeterSpec:
    """The paper's five-beam Doppler LIDAR, centre beam along the velocity, on `surface`."""
    return AltimeterSpec(beams=LIDAR_FIVE, pointing=PointingLaw("velocity"), surface=surface,
                         max_range_m=LIDAR_MAX_RANGE_M)


EXP6_SIM = replace(
    ASTEROID_SIM,
    initial=replace(ASTEROID_SIM.initial, polar_deg=(0.0, 22.5)),
    asteroid=replace(ASTEROID_SIM.asteroid, rotation_radps=box((-1e-5, 1e-5), (-1e-5, 1e-5), (-1e-5, 1e-5))),
    observation=lidar(BENNU_SPC),
)

# Where the paper is silent (REFERENCE, exp6), for every exp6 experiment: in every row, the MLP's
# too, the authors' value function is a GRU on the ground-truth shaping features [v - v_targ, t_go],
# not the LIDAR; the paper does not say whether its test used the mean action, and the authors'
# notebooks test both ways, so the tables report both.
EXP6_SILENT = {"critic_input": "shaping", "critic_recurrent": True, "test_modes": ("deterministic", "noise")}

# The authors' exp6 training problem where it differs from the paper's (REFERENCE, "exp6 initial
# conditions", "exp6 Doppler reading", beams, landing plane; inferred from their training logs):
# each item is an option of exp6 (experiments/variants.py), so `exp6@KEY=VALUE` changes it alone.
AUTHORS_EXP6 = {
    "speed": (0.35, 0.5),  # [m/s] about 0.35 to 0.5 (paper: 5 to 10 cm/s)
    "heading_error_deg": 180.0 / 16,  # aimed within pi/16 of the target (paper: +-45 deg)
    "polar_max_deg": 180.0 / 8,  # pi/8 (paper: 22.5 deg, the same)
    "mass": (450.0, 500.0),  # [kg] (paper: the same)
    "rotation": 0.0,  # rotation, SRP and (apparently) gravity all zero
    "srp": 0.0,
    "gravity_scale": 0.0,
    "shaping_v0": 1.0,  # [m/s] (paper: 0.5)
    "shaping_tau": 300.0,  # [s] (paper: 250)
    "isp": 210.0,  # [s] (paper: 225)
    "doppler": "radial",  # -(r_a . v) / range_k (paper: -d.v along each beam)
    "beam_offset_deg": 180.0 / 32,  # four beams at pi/32 around the centre beam (paper: 12 deg)
    "plane_clearance_m": 5.0,  # touchdown plane about 5 m above the model's highest vertex
}

EXP6 = ExperimentSpec(
    name="exp6",
    options=tuple(AUTHORS_EXP6),  # beyond the paper: the authors' choices, one at a time (exp6-authors)
    **EXP6_SILENT,
    description="Asteroid landing from five Doppler LIDAR beams over the Bennu SPC v20 shape model (12.58 m)",
    sim=EXP6_SIM,
    policies=("mlp", "gru1", "gru20", "gru60"),
    reproduces="Experiment 6 tables (exp6_pos, exp6_vel)",
    train_episodes=60_000,  # REFERENCE: exp6 trains on 60,000 episodes
    trim_chunks=True,  # retrained under issue 34 anyway: the faster update (TrainConfig.trim_chunks)
    paper=paper_tables(
        "Experiment 6",
        position_m={"mlp": (8.4, 22.5, 1533.2), "gru1": (44.6, 167.4, 1018.0),
                    "gru20": (9.8, 5.9, 36.8), "gru60": (7.9, 4.6, 28.2)},
        velocity={"mlp": (13.7, 5.1, 312.3), "gru1": (30.7, 77.4, 42.2),
                  "gru20": (22.8, 8.2, 54.9), "gru60": (14.6, 3.0, 35.7)},
        velocity_unit="cm/s",
    ),
)

EXP6_RADAR = ExperimentSpec(
    name="exp6-radar",
    description="exp6 over the coarse Nolan et al. (2013) radar shape model of Bennu (about 25 m)",
    sim=replace(EXP6_SIM, observation=lidar(BENNU_RADAR)),
    policies=("gru60",),
    reproduces="none (beyond the paper: exp6's GRU-60 on a coarser shape model)",
    train_episodes=60_000,
    trim_chunks=True,
    **EXP6_SILENT,
)

EXP6_AUTHORS = replace(
    variant(EXP6, **AUTHORS_EXP6),
    name="exp6-authors",
    description="exp6 as the authors trained it (REFERENCE): faster starts aimed closer to the target, no rotation, "
                "SRP or gravity, their shaping, Isp, radial Doppler, beams at pi/32 and landing plane",
    policies=("mlp", "gru20", "gru60"),
    reproduces="none (beyond the paper: the authors' exp6 training problem; exp6-authors@KEY=VALUE puts one item back)",
    paper=None,
)
