"""The policy-file contract (gnc_meta.guidance.contract): a policy file loaded for another
experiment or row is one line and exit 2; files from before the contract still load."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch
from cli_helpers import assert_user_error, invoke

from gnc_meta import experiments
from gnc_meta.common.errors import UserError
from gnc_meta.controllers import load_controller, policy_path
from gnc_meta.guidance import contract as policy_contract
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.guidance.contract import PolicyContract, observation_record
from gnc_meta.guidance.networks import ObsScaler, PolicyNet, save_policy
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.sensors import AltimeterSpec, StateFeatures


def write_policy(results_dir, experiment: str, row: str, trained_for: str, trained_as: str | None = None,
                 legacy: bool = False):
    """A policy file (untrained weights) of `trained_as` for experiment `trained_for`, placed
    at the `row` of `experiment`. `legacy`: no contract fields, as the committed files."""
    pid = parse_policy(trained_as or row)
    sim = experiments.get(trained_for).training_sim
    policy = PolicyNet(sim.obs_dim, LanderSim.act_dim, recurrent=pid.kind == "gru")
    path = policy_path(results_dir, experiment, parse_policy(row))
    path.parent.mkdir(parents=True, exist_ok=True)
    contract = None if legacy else PolicyContract(pid.name, trained_for, observation_record(sim), {"seed": 0})
    save_policy(path, policy, ObsScaler(sim.obs_dim), pid, sim.obs_dim, LanderSim.act_dim,
                extra={} if legacy else {"experiment": trained_for}, contract=contract)
    if legacy:  # strip the contract, as in files written before it existed
        payload = torch.load(path, weights_only=False)
        for key in PolicyContract(None, None, None, None).to_payload():
            payload.pop(key)
        torch.save(payload, path)
    return path


def other_experiment(name: str, same_obs: bool) -> str | None:
    """A registered experiment whose observation dimension is (not) that of `name`."""
    dim = experiments.get(name).sim.obs_dim
    for other, exp in experiments.REGISTRY.items():
        if other != name and (exp.sim.obs_dim == dim) == same_obs:
            return other
    return None


def test_a_policy_loads_for_its_own_experiment_and_row(tmp_path):
    for name in experiments.REGISTRY:
        write_policy(tmp_path, name, "gru20", name)
        controller = load_controller(experiments.get(name), parse_policy("gru20"), tmp_path)
        assert controller.contract.experiment == name and controller.contract.policy == "gru20"
        assert controller.contract.observation == observation_record(experiments.get(name).sim)


def test_legacy_files_without_a_contract_still_load(tmp_path):
    write_policy(tmp_path, "exp1", "mlp", "exp1", legacy=True)
    controller = load_controller(experiments.get("exp1"), parse_policy("mlp"), tmp_path)
    assert controller.contract.experiment is None and controller.contract.observation is None


def test_a_policy_copied_from_another_experiment_is_refused(tmp_path):
    name = "exp1"
    other = other_experiment(name, same_obs=True)  # exp2's shapes fit exp1: only the contract tells
    write_policy(tmp_path, name, "mlp", other)
    with pytest.raises(UserError, match=f"trained for {other}, not {name}"):
        load_controller(experiments.get(name), parse_policy("mlp"), tmp_path)
    assert_user_error(invoke("evaluate", name, "-p", "mlp", "--episodes", 5, "--results-dir", tmp_path),
                      "trained for", other)


def test_a_policy_with_another_observation_is_refused_even_without_a_contract(tmp_path):
    name = "exp1"
    other = other_experiment(name, same_obs=False)  # the asteroid: 4 observations, exp1 gives 5
    write_policy(tmp_path, name, "mlp", other, legacy=True)
    assert_user_error(invoke("evaluate", name, "-p", "mlp", "--episodes", 5, "--results-dir", tmp_path),
                      str(experiments.get(name).sim.obs_dim))


def test_a_policy_in_another_row_is_refused(tmp_path):
    write_policy(tmp_path, "exp1", "mlp", "exp1", trained_as="gru20")
    assert_user_error(invoke("evaluate", "exp1", "-p", "mlp", "--episodes", 5, "--results-dir", tmp_path),
                      "gru20")


def test_an_observation_of_the_same_size_but_another_kind_is_refused():
    sim = experiments.get("exp1").sim
    features = replace(sim, observation=StateFeatures())
    altimeter = replace(sim, observation=AltimeterSpec())
    recorded = PolicyContract("mlp", "exp1", observation_record(altimeter), None)
    policy_contract.check(PolicyContract("mlp", "exp1", observation_record(features), None), "exp1", features,
                          "mlp", Path("policy.pt"))
    with pytest.raises(UserError, match="AltimeterSpec"):
        policy_contract.check(recorded, "exp1", features, "mlp", Path("policy.pt"))


def test_checkpoints_from_before_the_observation_spec_still_match():
    from gnc_meta.common import io
    from gnc_meta.learning.ppo import TrainConfig
    from gnc_meta.learning.train import same_run

    for name, exp in experiments.REGISTRY.items():
        if not isinstance(exp.training_sim.observation, StateFeatures):
            continue  # sensor observations came after the observation spec: there is no legacy form
        identity = {"experiment": name, "policy": "mlp", "seed": 0, "train": io.to_jsonable(TrainConfig()),
                    "sim": io.to_jsonable(exp.training_sim)}
        legacy_sim = {k: v for k, v in identity["sim"].items() if k != "observation"}
        altitude = exp.training_sim.observation.altitude
        assert same_run({**identity, "sim": {**legacy_sim, "observe_altitude": altitude}}, identity, False)
        assert not same_run({**identity, "sim": {**legacy_sim, "observe_altitude": not altitude}}, identity, False)
