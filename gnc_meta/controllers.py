"""Build the controller for (experiment, policy): DR/DV from its config, a
learned policy from its checkpoint under results/<experiment>/<policy>/."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from gnc_meta.common import layout
from gnc_meta.common.errors import UserError
from gnc_meta.experiments import ExperimentSpec
from gnc_meta.guidance import contract
from gnc_meta.guidance.catalog import PolicyId, policy_names

if TYPE_CHECKING:  # torch is imported only to build a controller, so a missing policy is told at once
    from gnc_meta.guidance.base import Controller


class PolicyNotAvailable(UserError, LookupError):
    pass


def policy_path(results_dir: Path, experiment: str, policy: PolicyId, seed: int = 0) -> Path:
    return layout.seed_dir(results_dir, experiment, policy.name, seed) / layout.POLICY_FILE


def trained_seeds(results_dir: Path, experiment: str, policy: PolicyId) -> list[int]:
    """Training seeds of a learned row with a policy file (DR/DV: [0], it is not trained)."""
    if not policy.learned:
        return [0]
    return layout.seeds_with(results_dir, experiment, policy.name, layout.POLICY_FILE)


def available_policies(spec: ExperimentSpec, results_dir: Path) -> list[str]:
    """DR/DV where it is a baseline, plus every trained policy found on disk."""
    names = ["drdv"] if spec.drdv is not None else []
    return policy_names(names + layout.rows_with(results_dir, spec.name, layout.POLICY_FILE))


def train_option(policy: PolicyId) -> str:
    """The `gnc-meta train` option that names a learned row: --policy mlp, --steps T."""
    return f"--steps {policy.steps}" if policy.kind == "gru" else f"--policy {policy.kind}"


def _seed_and_dir(seed: int, results_dir: Path) -> str:
    return (f" --seed {seed}" if seed else "") + layout.dir_option(results_dir)


def drdv_pf_controller(spec: ExperimentSpec, results_dir: Path, particles: int | None = None) -> Controller:
    """DR/DV on a particle filter (gnc_meta.guidance.drdv_pf): only where the observation is
    altimeter or LIDAR beams (exp3*, exp6*). DR/DV as its experiment family flies it: Mars with
    the spec's gravity and thrust; the asteroid with exp5's tuned nominal gravity (exp6 shares its
    dynamics; the authors' 0.01 m/s^2 until exp5 is tuned), the thrust of the spec."""
    from gnc_meta.sim.sensors import AltimeterSpec

    if not isinstance(spec.sim.observation, AltimeterSpec):
        raise PolicyNotAvailable(f"drdv-pf navigates on altimeter or LIDAR readings; {spec.name} observes "
                                 f"{type(spec.sim.observation).__name__} (use it on exp3*, exp6*)")
    from gnc_meta.experiments import REGISTRY
    from gnc_meta.experiments.base import drdv_for
    from gnc_meta.guidance.drdv_pf import DrdvPfController
    from gnc_meta.guidance.filter_config import filter_for
    from gnc_meta.tuning import tuned_config

    sim = spec.sim
    if sim.asteroid is not None:
        drdv = replace(tuned_config(REGISTRY["exp5"], results_dir), thrust_max_n=sim.vehicle.thrust_max_n,
                       nominal_mass_kg=sim.vehicle.nominal_wet_mass_kg)
    else:
        drdv = drdv_for(sim)
    return DrdvPfController(sim, drdv, filter_for(sim.asteroid is not None, particles))


def load_controller(spec: ExperimentSpec, policy: PolicyId, results_dir: Path, seed: int = 0) -> Controller:
    if policy.kind == "drdv-pf":
        return drdv_pf_controller(spec, results_dir, policy.particles)
    if policy.kind == "drdv":
        if spec.drdv is None:
            raise PolicyNotAvailable(f"DR/DV is not a baseline of {spec.name} (the paper compares none there)")
        from gnc_meta.guidance.drdv import DrdvController
        from gnc_meta.tuning import tuned_config

        return DrdvController(tuned_config(spec, results_dir))
    if policy.kind == "external":  # its file lives wherever the user keeps it
        raise PolicyNotAvailable(f"{policy.name} is the row of an agent trained elsewhere; evaluate it with: "
                                 f"gnc-meta evaluate {spec.name} --policy-file FILE")
    path = policy_path(results_dir, spec.name, policy, seed)
    if not path.exists():
        raise PolicyNotAvailable(
            f"no trained {policy.name} policy for {spec.name} at {path}; "
            f"run: gnc-meta train {spec.name} {train_option(policy)}" + _seed_and_dir(seed, results_dir))
    from gnc_meta.guidance.networks import load_policy, load_tensors  # torch-heavy; only when needed

    checkpoint = path.parent / layout.CHECKPOINT_FILE
    if checkpoint.exists():  # a training of the row under way, or killed before it finished
        try:
            state = load_tensors(checkpoint)
            finished, update = bool(state["finished"]), state.get("update")
        except (ValueError, KeyError, TypeError, OSError) as exc:
            raise PolicyNotAvailable(f"cannot read {checkpoint} ({exc}); finish or redo the training: gnc-meta "
                                     f"train {spec.name} {train_option(policy)} --restart" + _seed_and_dir(seed, results_dir)) from None
        if not finished:
            raise PolicyNotAvailable(
                f"the training of {spec.name} {policy.name} is unfinished (checkpoint at update {update}), so "
                f"{path.name} is not its result; finish it: gnc-meta train {spec.name} {train_option(policy)} "
                f"--resume" + _seed_and_dir(seed, results_dir))
    controller = load_policy(path, fix=f"retrain it: gnc-meta train {spec.name} {train_option(policy)} --restart"
                                       + _seed_and_dir(seed, results_dir))
    contract.check(controller.contract, spec.name, spec.sim, policy.name, path)
    return controller
