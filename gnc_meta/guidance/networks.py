"""The paper's policy and value networks (Table 'Policy and Value Function network architecture').

Policy: tanh layers 10*obs_dim -> int(sqrt(h1*h3)) -> 10*act_dim -> act_dim (linear).
Value:  tanh layers 10*obs_dim -> int(sqrt(5*h1)) -> 5 -> 1 (linear).
In the meta-RL networks layer 2 is a GRU (one layer): `FusedGRU`, nn.GRU's equations and
parameters with a faster training pass on CPU (guidance/fused_gru.py).
Weights Xavier-normal (a GRU's per gate), biases zero; a Gaussian policy with a state-independent
log-variance (initially -1) whose mean is the action at test time (REFERENCE).
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from gnc_meta.common.errors import UserError
from gnc_meta.guidance import GRU_INIT, GRU_INITS
from gnc_meta.guidance.base import Controller
from gnc_meta.guidance.catalog import PolicyId
from gnc_meta.guidance.contract import PolicyContract
from gnc_meta.guidance.fused_gru import FusedGRU
from gnc_meta.sim.lander import Observation


class ObsScaler(nn.Module):
    """Exact running mean / variance over every observation seen;
    scaled = (x - mean) / (3 (std + 0.1)) (REFERENCE)."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(dim, dtype=torch.float64))  # sum of squared deviations

    def update(self, x: torch.Tensor) -> None:
        """Merge a batch (M, dim) into the running moments (Chan et al. parallel update)."""
        x = x.double().reshape(-1, self.mean.shape[0])
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_m2 = ((x - batch_mean) ** 2).sum(0)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        self.m2 += batch_m2 + delta**2 * self.count * n / total
        self.count.fill_(total)

    @property
    def std(self) -> torch.Tensor:
        return (self.m2 / self.count.clamp_min(1)).sqrt()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scaled = (x.double() - self.mean) / (3.0 * (self.std + 0.1))
        return scaled.float()


def _init(module: nn.Module, gru_init: str = GRU_INIT) -> None:
    """Xavier-normal weights, zero biases. A GRU's weight_ih / weight_hh stack its three gates'
    (H, in) matrices: `gru_init` says whether to draw over the stack or per gate (GRU_INITS)."""
    if gru_init not in GRU_INITS:
        raise ValueError(f"gru_init must be one of {GRU_INITS}, got {gru_init!r}")
    for name, p in module.named_parameters():
        if p.dim() >= 2:
            if gru_init == "per_gate" and name.endswith(("weight_ih_l0", "weight_hh_l0")):
                for gate in p.data.chunk(3, dim=0):
                    nn.init.xavier_normal_(gate)
            else:
                nn.init.xavier_normal_(p)
        elif "log_var" not in name:
            nn.init.zeros_(p)


class Trunk(nn.Module):
    """Four-layer tanh network whose layer 2 is either Linear+tanh or a GRU.

    forward(x (B, T, in), h (1, B, h2) or None) -> (y (B, T, out), h_T)."""

    def __init__(self, sizes: tuple[int, int, int, int, int], recurrent: bool):
        super().__init__()
        n_in, h1, h2, h3, n_out = sizes
        self.recurrent = recurrent
        self.hidden_size = h2
        self.l1 = nn.Linear(n_in, h1)
        self.l2 = FusedGRU(h1, h2, batch_first=True) if recurrent else nn.Linear(h1, h2)
        self.l3 = nn.Linear(h2, h3)
        self.out = nn.Linear(h3, n_out)

    def forward(self, x: torch.Tensor, h: torch.Tensor | None = None):
        y = torch.tanh(self.l1(x))
        if self.recurrent:
            if h is None:
                h = y.new_zeros(1, y.shape[0], self.hidden_size)
            y, h = self.l2(y, h)
        else:
            y = torch.tanh(self.l2(y))
        y = torch.tanh(self.l3(y))
        return self.out(y), h


def policy_sizes(obs_dim: int, act_dim: int) -> tuple[int, int, int, int, int]:
    h1, h3 = 10 * obs_dim, 10 * act_dim
    return obs_dim, h1, int(math.sqrt(h1 * h3)), h3, act_dim


def value_sizes(obs_dim: int) -> tuple[int, int, int, int, int]:
    h1 = 10 * obs_dim
    return obs_dim, h1, int(math.sqrt(5 * h1)), 5, 1


class PolicyNet(nn.Module):
    """Gaussian policy: mean from the trunk, diagonal log-variance a free parameter."""

    def __init__(self, obs_dim: int, act_dim: int, recurrent: bool, log_var_init: float = -1.0,
                 gru_init: str = GRU_INIT):
        super().__init__()
        self.trunk = Trunk(policy_sizes(obs_dim, act_dim), recurrent)
        self.log_var = nn.Parameter(torch.full((act_dim,), float(log_var_init)))
        _init(self, gru_init)

    def forward(self, x, h=None):
        return self.trunk(x, h)

    def log_prob(self, mean: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Gaussian log-density summed over action dimensions. (..., A) -> (...)."""
        var = self.log_var.exp()
        return -0.5 * (((action - mean) ** 2) / var + self.log_var + math.log(2 * math.pi)).sum(-1)


class ValueNet(nn.Module):
    def __init__(self, obs_dim: int, recurrent: bool, gru_init: str = GRU_INIT):
        super().__init__()
        self.trunk = Trunk(value_sizes(obs_dim), recurrent)
        _init(self, gru_init)

    def forward(self, x, h=None):
        y, h = self.trunk(x, h)
        return y.squeeze(-1), h


class LearnedPolicy(Controller):
    """A trained policy behind the controller interface: the deterministic mean action (the
    paper's test), or with `with_test_noise` the Gaussian it was trained with."""

    def __init__(self, policy: PolicyNet, scaler: ObsScaler, policy_id: PolicyId,
                 contract: PolicyContract | None = None):
        self.policy, self.scaler, self.policy_id = policy.eval(), scaler, policy_id
        self.contract = contract or PolicyContract(policy_id.name, None, None, None)
        self.name = policy_id.name
        self.config = {"policy": policy_id.name}
        self.noise: torch.Generator | None = None  # None: the mean action

    def with_test_noise(self, seed: int) -> "LearnedPolicy":
        """The same policy acting as in training: mean + exp(log_var / 2) * N(0, 1), the noise
        drawn on the CPU from a generator of its own seeded with `seed` (reproducible on any
        device; the episodes' draws are untouched, so the test episodes stay the same)."""
        noisy = LearnedPolicy(self.policy, self.scaler, self.policy_id, self.contract)
        noisy.noise = torch.Generator().manual_seed(seed)
        noisy.config = {**self.config, "test": "noise", "noise_seed": seed}
        return noisy

    def initial_state(self, n: int):
        if not self.policy.trunk.recurrent:
            return None
        return torch.zeros(1, n, self.policy.trunk.hidden_size, device=self.policy.log_var.device)

    def act(self, obs: Observation, state):
        x = self.scaler(obs.vector).unsqueeze(1)  # (N, 1, obs_dim)
        with torch.no_grad():
            mean, state = self.policy(x, state)
            action = mean.squeeze(1)
            if self.noise is not None:  # as ppo.policy_step draws it in training
                std = (0.5 * self.policy.log_var).exp()
                action = action + std * torch.randn(action.shape, generator=self.noise).to(action.device)
        return action.double(), state


def save_policy(path: Path, policy: PolicyNet, scaler: ObsScaler, policy_id: PolicyId,
                obs_dim: int, act_dim: int, extra: dict | None = None,
                contract: PolicyContract | None = None) -> None:
    """Write policy.pt: weights, scaler and the contract (gnc_meta.guidance.contract)."""
    from gnc_meta.common import io

    payload = {"format": "gnc-meta-policy-1", "kind": policy_id.kind, "steps": policy_id.steps,
               "obs_dim": obs_dim, "act_dim": act_dim, "policy": policy.state_dict(),
               "scaler": scaler.state_dict(), "extra": extra or {},  # load_policy maps them to its device
               **(contract or PolicyContract(policy_id.name, None, None, None)).to_payload()}
    save_tensors(path, payload)


def save_tensors(path: Path, payload) -> None:
    """torch.save, atomically, of a gnc-meta file (policy.pt, checkpoint.pt). Through an open
    file, not a path: torch names the zip's inner folder after a path's stem (here a random
    temporary), so identical payloads would get different bytes and sha256."""
    from gnc_meta.common import io

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            torch.save(payload, f)

    io.atomic_write(path, write)


def load_tensors(path: Path):
    """torch.load of a gnc-meta file (policy.pt, checkpoint.pt): tensors and plain containers
    only (weights_only), so that a file crafted to run code when unpickled is refused, whatever
    directory it sits in. ValueError, in one line, for anything else."""
    import pickle

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise ValueError("it holds Python objects other than tensors, which gnc-meta never writes "
                         "(refused unopened: unpickling them could run code)") from None


def load_policy(path: Path, device: torch.device | str | None = None,
                fix: str = "retrain it with gnc-meta train ... --restart") -> LearnedPolicy:
    """Read a policy.pt (tensors only, `load_tensors`); `fix`: what the refusal suggests."""
    try:
        payload = load_tensors(path)
        if not isinstance(payload, dict) or payload.get("format") != "gnc-meta-policy-1":
            raise ValueError("not a gnc-meta policy file")
        pid = PolicyId(payload["kind"], payload["steps"])
        policy = PolicyNet(payload["obs_dim"], payload["act_dim"], recurrent=pid.kind == "gru")
        policy.load_state_dict(payload["policy"])
        scaler = ObsScaler(payload["obs_dim"])
        scaler.load_state_dict(payload["scaler"])
        contract = PolicyContract.from_payload(payload, input_size=policy.trunk.l1.in_features)
    except Exception as exc:  # a corrupt or mismatched file is a user-facing problem
        reason = " ".join(str(exc).split())  # torch's state-dict errors run over several lines
        reason = reason.split(". ")[0].rstrip(".")  # torch's zip errors go on with advice of their own
        raise UserError(f"cannot load policy {path}: {reason}; {fix}") from None
    return LearnedPolicy(policy.to(device), scaler.to(device), pid, contract)
