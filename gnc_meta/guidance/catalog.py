"""Policy names: 'drdv', 'mlp' (the paper's "RL") and 'gruT' (T-step meta-RL)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from gnc_meta.errors import UserError

UNROLL_STEPS = (1, 20, 60, 120, 200)  # the unroll lengths the paper reports


class UnknownPolicy(UserError, ValueError):
    pass


@dataclass(frozen=True)
class PolicyId:
    kind: str  # "drdv" | "mlp" | "gru"
    steps: int | None = None  # GRU unroll length T

    @property
    def name(self) -> str:
        return f"gru{self.steps}" if self.kind == "gru" else self.kind

    @property
    def label(self) -> str:
        if self.kind == "drdv":
            return "DR/DV"
        if self.kind == "mlp":
            return "RL"
        return f"Meta-RL {self.steps} step" + ("" if self.steps == 1 else "s")

    @property
    def learned(self) -> bool:
        return self.kind != "drdv"


def parse_policy(text: str) -> PolicyId:
    """'drdv' | 'mlp' | 'gru<T>' (T >= 1) -> PolicyId."""
    name = text.strip().lower()
    if name in ("drdv", "mlp"):
        return PolicyId(name)
    match = re.fullmatch(r"gru(\d+)", name)
    if match and int(match.group(1)) >= 1:
        return PolicyId("gru", int(match.group(1)))
    raise UnknownPolicy(f"unknown policy {text!r}; use drdv, mlp or gru<T> with T >= 1 (e.g. gru20)")


def sort_key(name: str) -> tuple[int, int]:
    """Table order: DR/DV, RL, then meta-RL by unroll length."""
    pid = parse_policy(name)
    return ({"drdv": 0, "mlp": 1, "gru": 2}[pid.kind], pid.steps or 0)
