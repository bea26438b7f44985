"""Agents trained elsewhere as `Controller`s, so that `gnc-meta evaluate EXP --policy-file FILE`
tests them on the same 10,000 test episodes as the paper's rows (docs/ecosystem.md).

Two file formats, told apart by their suffix:

* `.zip`: a Stable-Baselines3 or sb3-contrib model (`model.save(...)`) of any algorithm
  with a Box action space (PPO, A2C, SAC, TD3, RecurrentPPO, TQC, ...), acting
  deterministically (`model.predict(obs, deterministic=True)`, whose actions SB3 clips to
  the Box(-1, 1) action space as in training). Recurrent models carry their LSTM state
  from step to step, as in a Gymnasium episode.
* `.pt2`: a `torch.export` program (`torch.export.save`) mapping float32 observations
  (N, obs_dim) to actions (N, 3), as examples/cleanrl_ppo.py writes; stateless.

Both are code, not data: an SB3 zip holds cloudpickled Python objects and a torch.export
archive may hold pickles, and loading either runs what they hold. `load_external` therefore
refuses a file unless the caller says it trusts it (`gnc-meta evaluate --trust-policy-file`).
gnc-meta's own files (policy.pt, checkpoint.pt) are read as tensors only and are safe to open.

Both see exactly what the Gymnasium environment gives them: the spec's observation vector
as float32, unnormalised (an agent trained under VecNormalize needs its statistics folded
into the network first). The row is `ext-<file stem>` (catalog.EXTERNAL_PREFIX), so its
results never overwrite the paper's rows.
"""

from __future__ import annotations

import hashlib
import importlib
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gnc_meta.common.errors import UserError
from gnc_meta.guidance.base import Controller
from gnc_meta.guidance.catalog import PolicyId, external_policy
from gnc_meta.sim.lander import LanderSim, Observation
from gnc_meta.sim.spec import LanderSpec

# SB3 zips do not name their algorithm; the policy class they hold tells it. A recurrent
# policy subclasses ActorCriticPolicy, so RecurrentPPO is tried first. Prediction uses only
# the policy, so A2C / TRPO zips may load as PPO, and DDPG ones as TD3.
SB3_ALGORITHMS = (("sb3_contrib", "RecurrentPPO"), ("stable_baselines3", "PPO"), ("stable_baselines3", "SAC"),
                  ("stable_baselines3", "TD3"), ("sb3_contrib", "TQC"), ("sb3_contrib", "CrossQ"),
                  ("sb3_contrib", "ARS"))
FORMATS = {".zip": "stable-baselines3", ".pt2": "torch.export"}


class BadPolicyFile(UserError, ValueError):
    pass


def row_for(path: Path) -> PolicyId:
    """The table row of the agent in `path`: ext-<file stem>."""
    return external_policy(path.stem)


def source_record(path: Path, fmt: str, detail: str) -> dict[str, str]:
    """What the manifest records about the file (the evaluation is traceable to its bytes)."""
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "format": fmt,
            "class": detail}


class SB3Controller(Controller):
    """A Stable-Baselines3 model acting deterministically on the batch of observations.
    State: None, or a recurrent model's LSTM state, a tuple of (layers, N, H) arrays."""

    def __init__(self, model, source: dict[str, str]):
        self.model, self.source = model, source
        self.name = source["class"]

    def act(self, obs: Observation, state: Any) -> tuple[torch.Tensor, Any]:
        x = obs.vector.to(torch.float32).cpu().numpy()
        starts = np.zeros(len(x), dtype=bool)  # an episode's first step gets state None (zeros)
        actions, state = self.model.predict(x, state=state, episode_start=starts, deterministic=True)
        return torch.as_tensor(np.asarray(actions, dtype=np.float64), device=obs.vector.device), state

    def keep(self, state: Any, mask: torch.Tensor) -> Any:
        if state is None:
            return None
        rows = mask.cpu().numpy()
        return tuple(part[:, rows] for part in state)


class ExportedController(Controller):
    """A torch.export program: float32 observations (N, obs_dim) -> actions (N, 3)."""

    def __init__(self, module: torch.nn.Module, source: dict[str, str]):
        self.module, self.source = module, source
        self.name = "torch.export program"

    def act(self, obs: Observation, state: Any) -> tuple[torch.Tensor, Any]:
        with torch.no_grad():
            action = self.module(obs.vector.to(torch.float32).cpu())
        return action.to(dtype=torch.float64, device=obs.vector.device), None


def _load_sb3(path: Path):
    try:
        from stable_baselines3.common.save_util import load_from_zip_file
    except ImportError:
        raise BadPolicyFile(f"{path} is a Stable-Baselines3 model: install it with pip install stable-baselines3 "
                            "(and sb3-contrib for RecurrentPPO, TQC, ...)") from None
    try:
        data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    except Exception as exc:
        raise BadPolicyFile(f"cannot read {path} as a Stable-Baselines3 model ({_first_line(exc)})") from None
    policy_class = data.get("policy_class") if isinstance(data, dict) else None
    if not isinstance(policy_class, type):
        raise BadPolicyFile(f"{path} is a zip file but not a Stable-Baselines3 model (it has no policy class); "
                            "save one with model.save(PATH)")
    for module, name in SB3_ALGORITHMS:
        try:
            algorithm = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError):
            continue
        if any(isinstance(p, type) and issubclass(policy_class, p) for p in algorithm.policy_aliases.values()):
            try:
                return algorithm.load(path, device="cpu"), f"{module}.{name}"
            except Exception as exc:
                raise BadPolicyFile(f"cannot load {path} with {module}.{name} ({exc})") from None
    raise BadPolicyFile(f"{path} holds a {policy_class.__name__}, which none of "
                        f"{', '.join(n for _, n in SB3_ALGORITHMS)} uses (is sb3-contrib installed?)")


def _check_spaces(path: Path, model, spec: LanderSpec) -> None:
    obs_shape = getattr(model.observation_space, "shape", None)
    act_shape = getattr(model.action_space, "shape", None)
    if obs_shape != (spec.obs_dim,) or act_shape != (LanderSim.act_dim,):
        raise BadPolicyFile(f"{path} was trained on observations {obs_shape} and actions {act_shape}; this "
                            f"experiment has observations ({spec.obs_dim},) and actions ({LanderSim.act_dim},)")


def _first_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _load_exported(path: Path, spec: LanderSpec) -> torch.nn.Module:
    # torch.export.load logs the real error, with a traceback, then raises a vague one: keep the log's.
    logged: list[logging.LogRecord] = []
    capture = logging.Handler()
    capture.emit = logged.append
    export_log = logging.getLogger("torch")  # torch.export and the archive readers under torch._*
    handlers, propagate = export_log.handlers, export_log.propagate
    export_log.handlers, export_log.propagate = [capture], False
    try:
        module = torch.export.load(str(path)).module()
    except Exception as exc:
        causes = [r.exc_info[1] for r in logged if r.exc_info and r.exc_info[1] is not None]
        raise BadPolicyFile(f"cannot load {path} as a torch.export program ({_first_line(causes[-1] if causes else exc)}); "
                            "write it with torch.export.save (docs/ecosystem.md)") from None
    finally:
        export_log.handlers, export_log.propagate = handlers, propagate
    try:
        out = module(torch.zeros(2, spec.obs_dim))
    except Exception as exc:
        raise BadPolicyFile(f"cannot run {path} as a torch.export program on observations (N, {spec.obs_dim}) "
                            f"({_first_line(exc)})") from None
    if tuple(out.shape) != (2, LanderSim.act_dim):
        raise BadPolicyFile(f"{path} maps observations (N, {spec.obs_dim}) to {tuple(out.shape)[1:]}, "
                            f"not to actions (N, {LanderSim.act_dim})")
    return module


TRUST_OPTION = "--trust-policy-file"


def check_trusted(path: Path, trusted: bool) -> None:
    """Refuse to open an outside agent's file unless the user said it is trusted: loading it runs code."""
    if not path.is_file():
        raise BadPolicyFile(f"no policy file at {path}")
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise BadPolicyFile(f"{path}: use a Stable-Baselines3 model (.zip) or a torch.export program (.pt2)")
    if not trusted:
        raise BadPolicyFile(f"{path} is a {fmt} file, and loading one runs the Python code it holds; "
                            f"if you trust where it came from, pass {TRUST_OPTION}")


def load_external(path: Path, spec: LanderSpec, trusted: bool = False) -> Controller:
    """The controller of the agent in `path` (a .zip or .pt2 file) for a simulator `spec`;
    `trusted`: the user accepts that loading it runs the code it holds."""
    check_trusted(path, trusted)
    fmt = FORMATS[path.suffix.lower()]
    if fmt == "torch.export":
        module = _load_exported(path, spec)
        return ExportedController(module, source_record(path, fmt, "torch.export.ExportedProgram"))
    model, algorithm = _load_sb3(path)
    _check_spaces(path, model, spec)
    return SB3Controller(model, source_record(path, fmt, algorithm))
