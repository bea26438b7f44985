"""The contract a policy file records with the experiment it was trained for.

policy.pt holds, beside the weights: the policy id (gru20, ...), the experiment's name,
its observation spec and the training identity (experiment, policy, seed, TrainConfig,
simulator spec). Loading the file for another experiment or row is refused with one
line (a UserError). Files written before the contract existed lack these fields: what
is missing is unknown and accepted (their kind, steps and obs_dim are always checked).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gnc_meta.common.errors import UserError
from gnc_meta.sim.spec import LanderSpec, upgrade_observation_json


class PolicyMismatch(UserError, ValueError):
    pass


def observation_record(sim: LanderSpec) -> dict[str, Any]:
    """The observation spec as JSON, with its type (two sensor specs may share field names)."""
    from gnc_meta.common import io

    return {"type": type(sim.observation).__name__, **io.to_jsonable(sim.observation)}


@dataclass(frozen=True)
class PolicyContract:
    policy: str | None  # policy id, e.g. "gru20"
    experiment: str | None  # the experiment trained for
    observation: dict | None  # observation_record of its training simulator
    training: dict | None  # the training identity (gnc_meta.learning.train)
    input_size: int | None = None  # the network's input width (set on loading, not stored)

    def to_payload(self) -> dict[str, Any]:
        return {"policy_id": self.policy, "experiment": self.experiment, "observation": self.observation,
                "training": self.training}

    @classmethod
    def from_payload(cls, payload: dict, input_size: int) -> "PolicyContract":
        """The contract of a loaded policy.pt; older files: the id from kind and steps, the experiment from extra."""
        from gnc_meta.guidance.catalog import PolicyId

        extra = payload.get("extra") or {}
        return cls(policy=payload.get("policy_id") or PolicyId(payload["kind"], payload["steps"]).name,
                   experiment=payload.get("experiment") or extra.get("experiment"),
                   observation=payload.get("observation"), training=payload.get("training"),
                   input_size=input_size)


def check(contract: PolicyContract, experiment: str, sim: LanderSpec, row: str, path: Path) -> None:
    """Refuse a policy file recorded for another experiment, row or observation."""
    retrain = f"retrain it: gnc-meta train {experiment}"
    if contract.input_size is not None and contract.input_size != sim.obs_dim:
        raise PolicyMismatch(f"policy file {path} takes {contract.input_size} observations, "
                             f"{experiment} gives {sim.obs_dim}: it belongs to another experiment; {retrain}")
    if contract.policy is not None and contract.policy != row:
        raise PolicyMismatch(f"policy file {path} holds a {contract.policy} policy, not {row}; {retrain}")
    if contract.experiment is not None and contract.experiment != experiment:
        raise PolicyMismatch(f"policy file {path} was trained for {contract.experiment}, not {experiment}; "
                             f"move it back or {retrain}")
    trained_shape = ((contract.observation or {}).get("surface") or {}).get("sha256")
    shape = (observation_record(sim).get("surface") or {})
    if trained_shape is not None and shape.get("sha256") not in (None, trained_shape):
        raise PolicyMismatch(f"policy file {path} was trained on the shape model with sha256 {trained_shape[:12]}..., "
                             f"but {experiment} casts its beams on {shape.get('path')} (sha256 "
                             f"{shape['sha256'][:12]}...); {retrain}")
    if contract.observation is not None and (upgrade_observation_json(contract.observation)
                                             != upgrade_observation_json(observation_record(sim))):
        raise PolicyMismatch(f"policy file {path} observes {contract.observation}, but {experiment} gives "
                             f"{observation_record(sim)}; {retrain}")
