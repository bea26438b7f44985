"""Variants of an experiment: one physics option changed, named NAME@key=value[,key=value]
(a range option's value is LOW..HIGH, a choice's a word: exp6@speed=0.35..0.5,doppler=radial).

`gnc-meta run exp1 --lateral-factor 2.5` trains and tests `exp1@lateral_factor=2.5`, whose
results live in their own directory, and every command accepts that name back. Each
experiment lists the options that make sense for it (`ExperimentSpec.options`); the
`run` subcommand of each experiment offers exactly those as flags.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable

from gnc_meta.common.errors import UserError
from gnc_meta.common.layout import number_text
from gnc_meta.experiments.base import ExperimentSpec
from gnc_meta.sim.default_terrain import RELIEFS
from gnc_meta.sim.sensors import DOPPLER_MODELS
from gnc_meta.sim.spec import AsteroidSpec, LanderSpec, box


class BadVariant(UserError, ValueError):
    pass


RANGE_SEPARATOR = ".."  # a range option's value: LOW..HIGH (exp6@speed=0.35..0.5)


@dataclass(frozen=True)
class SimOption:
    """One physics option: how it changes a simulator, its range, and its --help line.
    `kind` "number" takes one number; "range" two, LOW..HIGH, each within the bounds, low <= high;
    "choice" one of `choices`."""

    apply: Callable[[LanderSpec, Any], LanderSpec]
    low: float  # the smallest value allowed
    low_inclusive: bool
    high: float  # the largest value allowed (inclusive; inf: none)
    expected: str  # the range, in words, for the error message
    help: str
    kind: str = "number"
    choices: tuple[str, ...] = ()
    whole: bool = False  # whole numbers only (a seed)

    def check(self, value, name: str):
        if self.kind == "choice":
            if value not in self.choices:
                raise BadVariant(f"{name} must be one of {', '.join(self.choices)}, got {value!r}")
            return value
        numbers = tuple(value) if self.kind == "range" else (value,)
        for number in numbers:
            above = number >= self.low if self.low_inclusive else number > self.low
            whole = not self.whole or float(number).is_integer()
            if not (above and number <= self.high and math.isfinite(number) and whole):  # NaN fails every comparison
                raise BadVariant(f"{name} must be {self.expected}, got {self.text(value)}")
        if self.kind == "range" and (len(numbers) != 2 or numbers[0] > numbers[1]):
            raise BadVariant(f"{name} must be LOW{RANGE_SEPARATOR}HIGH with LOW <= HIGH, got {self.text(value)}")
        return value

    def parse(self, text: str, name: str):
        """The checked value written as `text` (in a variant's name, or a --flag)."""
        if self.kind == "choice":
            return self.check(text.strip(), name)
        parts = text.split(RANGE_SEPARATOR) if self.kind == "range" else [text]
        form = f"two numbers LOW{RANGE_SEPARATOR}HIGH" if self.kind == "range" else "a number"
        try:
            numbers = tuple(float(part) for part in parts)
        except ValueError:
            numbers = ()
        if len(numbers) != (2 if self.kind == "range" else 1):
            raise BadVariant(f"bad value {text!r} for {name}; expected {form}")
        return self.check(numbers if self.kind == "range" else numbers[0], name)

    def text(self, value) -> str:
        """`value` as a variant's name writes it."""
        if self.kind == "choice":
            return str(value)
        if self.kind == "range":
            return RANGE_SEPARATOR.join(number_text(v) for v in value)
        return number_text(value)


def _with_failure(sim: LanderSpec, **changes) -> LanderSpec:
    return replace(sim, engine_failure=replace(sim.engine_failure, **changes))


def _with_bias(sim: LanderSpec, p: float) -> LanderSpec:
    b = box(*[(-p, p)] * 3)
    return replace(sim, bias=replace(sim.bias, position=b, velocity=b))


def _with_isp(sim: LanderSpec, isp: float) -> LanderSpec:
    return replace(sim, vehicle=replace(sim.vehicle, isp_s=isp))


def _with_thrust_min(sim: LanderSpec, newtons: float) -> LanderSpec:
    if newtons >= sim.vehicle.thrust_max_n:
        raise BadVariant(f"thrust_min must be below the maximum thrust ({sim.vehicle.thrust_max_n:g} N), got {newtons:g}")
    return replace(sim, vehicle=replace(sim.vehicle, thrust_min_n=newtons))


MARS_PHYSICS = ("paper", "authors")  # the `physics` option's choices


def _with_physics(sim: LanderSpec, physics: str) -> LanderSpec:
    from gnc_meta.experiments.mars import authors_training_sim

    return authors_training_sim(sim) if physics == "authors" else sim


def _with_asteroid(sim: LanderSpec, **boxes) -> LanderSpec:
    return replace(sim, asteroid=replace(sim.asteroid, **boxes))


def _symmetric(v: float):
    return box(*[(-v, v)] * 3)


def _with_initial(sim: LanderSpec, **changes) -> LanderSpec:
    return replace(sim, initial=replace(sim.initial, **changes))


def _with_shaping(sim: LanderSpec, **changes) -> LanderSpec:
    return replace(sim, shaping=replace(sim.shaping, **changes))


def _with_sensor(sim: LanderSpec, **changes) -> LanderSpec:
    return replace(sim, observation=replace(sim.observation, **changes))


def _with_beam_offset(sim: LanderSpec, degrees: float) -> LanderSpec:
    """Every beam off the boresight at `degrees`; a centre beam stays the centre beam."""
    beams = sim.observation.beams
    offsets = tuple(degrees if off else 0.0 for off in beams.off_boresight_deg)
    return _with_sensor(sim, beams=replace(beams, off_boresight_deg=offsets))


def _with_gravity_scale(sim: LanderSpec, scale: float) -> LanderSpec:
    """The asteroid mass range as `scale` times the paper's (not the spec's, so 1 puts it back)."""
    paper = AsteroidSpec().mass_kg
    return _with_asteroid(sim, mass_kg=replace(paper, low=tuple(scale * m for m in paper.low),
                                               high=tuple(scale * m for m in paper.high)))


def _with_generated_map(sim: LanderSpec, name: str, **params) -> LanderSpec:
    """The default map generated again with one of its parameters changed (DefaultTerrain), on
    top of the changes an earlier option of the variant made to it."""
    from gnc_meta.sim.default_terrain import DEFAULT, DEFAULT_PATH, GENERATED_PARAMS, generated_map

    surface = sim.observation.surface
    if surface.path != DEFAULT_PATH and surface.path not in GENERATED_PARAMS:
        raise BadVariant(f"{name} changes the default exp3 map, which this variant has replaced ({surface.path})")
    changes = {key: value for key, value in {**GENERATED_PARAMS.get(surface.path, {}), **params}.items()
               if value != getattr(DEFAULT, key)}
    if not changes:  # the default values: the committed map
        return sim
    if changes.get("relief") and ("seed" in changes or "texture_seed" in changes):
        raise BadVariant("dtm_seed and dtm_texture_seed draw the relief that dtm_relief replaces; set only one of them")
    try:
        path, sha256 = generated_map(**changes)
    except ValueError as error:  # a relief on which no hill gives the target's ground height
        raise BadVariant(f"{name}: {error}; try another value") from None
    from gnc_meta.sim.terrain import read_terrain

    ground = read_terrain(path, sha256).elevation_at(*surface.target_m[:2])
    if ground >= surface.target_m[2]:
        raise BadVariant(f"{name}: that map's ground under the target ({ground:.1f} m) is above the target "
                         f"({surface.target_m[2]:g} m); try another value")
    return _with_sensor(sim, surface=replace(surface, path=path, sha256=sha256))


_DIVISOR = "a finite divisor of the failed thrust, at least 1"  # a failed engine keeps 1 / factor of its thrust
SIM_OPTIONS: dict[str, SimOption] = {
    "lateral_factor": SimOption(lambda sim, v: _with_failure(sim, lateral_factor=v), 1.0, True, math.inf, _DIVISOR,
                                "Divisor of the failed x or y thrust (paper tables: 2.5; training: 2)."),
    "vertical_factor": SimOption(lambda sim, v: _with_failure(sim, vertical_factor=v), 1.0, True, math.inf, _DIVISOR,
                                 "Divisor of the z thrust on failure (paper: 1.5)."),
    "failure_prob": SimOption(lambda sim, v: _with_failure(sim, probability=v), 0.0, True, 1.0,
                              "a probability from 0 to 1", "Probability of an engine failure per episode (paper: 0.5)."),
    "isp": SimOption(_with_isp, 0.0, False, math.inf, "a finite positive number",
                     "Specific impulse in s (paper: 225, exp2 225 / 6 = 37.5; the authors: 210, exp2 35)."),
    "thrust_min": SimOption(_with_thrust_min, 0.0, True, math.inf, "a finite thrust >= 0 in N",
                            "Minimum thrust in N (paper: 2,000; the authors' exp1: 4,000, REFERENCE)."),
    "physics": SimOption(_with_physics, 0.0, True, math.inf, "", "Mars physics of the episodes: paper, or "
                         "authors (the authors' implementation: Isp 210 s, exp1 thrust 4,000 to 24,000 N, disturbance "
                         "+-0.186 m/s^2, initial mass +-5 %; REFERENCE).", kind="choice", choices=MARS_PHYSICS),
    "bias": SimOption(_with_bias, 0.0, False, math.inf, "a finite positive number",
                      "Half-width of the per-axis bias fractions p_r, p_v (paper: 0.1)."),
    "rotation": SimOption(lambda sim, v: _with_asteroid(sim, rotation_radps=_symmetric(v)), 0.0, True, math.inf,
                          "a finite number >= 0", "Half-width of the asteroid's per-axis rotation rate in rad/s "
                          "(paper: 1e-3 in exp5, 1e-5 in exp6; 0: no rotation)."),
    "srp": SimOption(lambda sim, v: _with_asteroid(sim, srp_mps2=_symmetric(v)), 0.0, True, math.inf,
                     "a finite number >= 0", "Half-width of the per-axis solar radiation pressure acceleration in "
                     "m/s^2 (paper: 1e-6; 0: none)."),
    "dtm_seam_x_m": SimOption(lambda sim, v: _with_generated_map(sim, "dtm_seam_x_m", seam_x_m=v), 4000.0, True,
                              8000.0, "a DTM-frame x from 4,000 to 8,000 m",
                              "Where the default exp3 map's doubling reflects it, as a DTM-frame x in m (default "
                              "4,000: the target's north-south line; 5,250: the authors' 10,500-post width, the "
                              "seam 1,250 m east of the target). West of x = 4,000 the map keeps its relief, rescaled "
                              "to 0 to 380 m. Moved, it trains worse (docs/findings.md)."),
    "dtm_tilt_y": SimOption(lambda sim, v: _with_generated_map(sim, "dtm_tilt_y", tilt_y_m_per_km=v), -math.inf,
                            True, math.inf, "a finite slope in m per km",
                            "A north-south ramp added to the default exp3 map's relief before its rescale to 0 to "
                            "380 m, in m per km of y (zero on the target's row; default 0): does a large-scale slope "
                            "make the position readable? (docs/findings.md)."),
    "dtm_tilt_x": SimOption(lambda sim, v: _with_generated_map(sim, "dtm_tilt_x", tilt_x_m_per_km=v), -math.inf,
                            True, math.inf, "a finite slope in m per km",
                            "An east-west ramp added to the default exp3 map's relief before its rescale to 0 to "
                            "380 m, in m per km of x east of the doubling's seam, where the descents fly (mirrored "
                            "west of it; zero on the seam; default 0). Our map's own is about -60 m/km there: does "
                            "it make the position readable? (docs/findings.md)."),
    "dtm_relief": SimOption(lambda sim, v: _with_generated_map(sim, "dtm_relief", relief=v), 0.0, True, math.inf, "",
                            "A real relief in place of the default exp3 map's drawn valley, hills and texture, "
                            "rescaled to 0 to 380 m and given the same hill about the target (323.3 m under it): "
                            "jacksboro, an Earth DEM of 74.5 x 92.5 m posts (no Mars DTM of that size can be had "
                            "here; data/dtm/README.md). Is our drawn map like a real one? (docs/findings.md).",
                            kind="choice", choices=tuple(RELIEFS)),
    "dtm_texture_seed": SimOption(lambda sim, v: _with_generated_map(sim, "dtm_texture_seed", texture_seed=int(v)),
                                  1.0, True, 2.0 ** 32 - 1, "a whole number from 1 to 2^32 - 1",
                                  "The texture (the recipe's 400 sinusoids, 30 m to 1 km) of the map that dtm_seed=S "
                                  "draws, over this map's valley and hills: which of the two makes a map readable? "
                                  "(docs/findings.md).", whole=True),
    "dtm_seed": SimOption(lambda sim, v: _with_generated_map(sim, "dtm_seed", seed=int(v)), 0.0, True, 2.0 ** 32 - 1,
                          "a whole number from 0 to 2^32 - 1",
                          "Seed of the default exp3 map's random hills and texture (default 20190603): another map "
                          "of the same kind, the same valley, hill top and 323.3 m under the target, to tell what "
                          "belongs to our generated map from what belongs to the training (docs/findings.md).",
                          whole=True),
    # The asteroid's initial conditions, shaping, gravity and LIDAR, one option per item of the
    # authors' exp6 (REFERENCE, the exp6-authors experiment), so that each can be ablated.
    "speed": SimOption(lambda sim, v: _with_initial(sim, speed_mps=tuple(v)), 0.0, False, math.inf,
                       "finite positive speeds", "Initial speed range in m/s, LOW..HIGH (paper: 0.05..0.1; the "
                       "authors' exp6: about 0.35..0.5).", kind="range"),
    "heading_error_deg": SimOption(lambda sim, v: _with_initial(sim, heading_error_deg=(-v, v)), 0.0, True, 180.0,
                                   "an angle from 0 to 180", "Half-width of the initial heading error from the line "
                                   "of sight to the target in deg (paper: 45; the authors' exp6: pi/16 = 11.25)."),
    "polar_max_deg": SimOption(lambda sim, v: _with_initial(sim, polar_deg=(0.0, v)), 0.0, True, 90.0,
                               "an angle from 0 to 90", "Largest polar angle of the initial position in deg (paper: "
                               "45 in exp5, 22.5 in exp6; the authors' exp6: pi/8 = 22.5)."),
    "mass": SimOption(lambda sim, v: _with_initial(sim, mass_kg=tuple(v)), 0.0, False, math.inf,
                      "finite positive masses", "Initial lander mass range in kg, LOW..HIGH (paper and the authors' "
                      "exp6: 450..500).", kind="range"),
    "gravity_scale": SimOption(_with_gravity_scale, 0.0, True, math.inf, "a finite number >= 0",
                               "Asteroid mass, hence gravity, as a multiple of the paper's 2e10 to 2e11 kg (paper: 1; "
                               "the authors' exp6: 0, no gravity)."),
    "shaping_v0": SimOption(lambda sim, v: _with_shaping(sim, v0_mps=v), 0.0, False, math.inf,
                            "a finite positive speed", "Speed v_o of the shaping field in m/s (paper: 0.5; the "
                            "authors: 1.0)."),
    "shaping_tau": SimOption(lambda sim, v: _with_shaping(sim, tau1_s=v), 0.0, False, math.inf,
                             "a finite positive time", "Time constant tau of the shaping field in s (paper: 250; "
                             "the authors: 300)."),
    "doppler": SimOption(lambda sim, v: _with_sensor(sim, doppler=v), 0.0, True, math.inf, "", "LIDAR Doppler "
                         "reading: beam, the closing speed along each beam -d.v (paper), or radial, -(r_a . v) / range "
                         "with r_a from the shape model's centre (the authors' exp6).", kind="choice",
                         choices=DOPPLER_MODELS),
    "beam_offset_deg": SimOption(_with_beam_offset, 0.0, False, 90.0, "an angle above 0 and at most 90",
                                 "Angle of the LIDAR beams around the centre beam in deg (paper: 12; the authors: "
                                 "pi/32 = 5.625)."),
    "plane_clearance_m": SimOption(
        lambda sim, v: _with_sensor(sim, surface=replace(sim.observation.surface, top_clearance_m=v)), 0.0, True,
        math.inf, "a finite height >= 0", "Height in m of the touchdown plane (through the target) above the shape "
        "model's highest vertex (default: the model's pole point on the plane; the authors' exp6: about 5)."),
}


def variant(spec: ExperimentSpec, **changes) -> ExperimentSpec:
    """`spec` with some physics options changed (None: unchanged), named after the changes;
    each value (or its text, as a --flag gives it) is checked and must be one of the
    experiment's options."""
    changed = {}
    for key, value in changes.items():
        if value is None:
            continue
        if key not in spec.options:
            raise BadVariant(f"{spec.name} has no option {key!r}; its options: {', '.join(spec.options) or 'none'}")
        option, flag = SIM_OPTIONS[key], f"--{key.replace('_', '-')}"
        changed[key] = option.parse(value, flag) if isinstance(value, str) else option.check(value, flag)
    if not changed:
        return spec
    sims = []
    for sim in (spec.sim, spec.training_sim):
        for key, value in changed.items():
            sim = SIM_OPTIONS[key].apply(sim, value)
        sims.append(sim)
    suffix = ",".join(f"{k}={SIM_OPTIONS[k].text(v)}" for k, v in sorted(changed.items()))
    return replace(spec, name=f"{spec.name}@{suffix}", sim=sims[0], train_sim=sims[1])


def parse(name: str, get: Callable[[str], ExperimentSpec]) -> ExperimentSpec:
    """A registered experiment, or a variant written as NAME@key=value,key=value
    (the directory names that `run` gives experiments with changed options)."""
    base, _, text = name.partition("@")
    spec = get(base)
    if not text:
        return spec
    values = {}
    for item in text.split(","):
        key, eq, value = item.partition("=")
        if not eq or key not in spec.options:
            raise BadVariant(f"bad variant {item!r} in {name!r}; use key=value with key one of "
                             f"{', '.join(spec.options) or '(none: ' + base + ' has no options)'}")
        if key in values:
            raise BadVariant(f"{key} is given twice in {name!r}; give each option once")
        values[key] = SIM_OPTIONS[key].parse(value, f"{key} in {name!r}")
    return variant(spec, **values)
