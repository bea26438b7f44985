"""Policy names: 'drdv', 'drdv-pf' (DR/DV on a particle filter fed by the altimeter or LIDAR
readings; the sensor experiments only; 'drdv-pfN': the same with N particles instead of the
default, its own row), 'mlp' (the paper's "RL"), 'gruT' (T-step meta-RL) and 'ext-NAME' (an
agent trained elsewhere, evaluated with `gnc-meta evaluate --policy-file`)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from gnc_meta.common.errors import UserError
from gnc_meta.guidance.filter_config import DEFAULT_PARTICLES, check_particles

KINDS = ("drdv", "drdv-pf", "mlp", "gru", "external")  # the policy kinds, in the tables' order
UNROLL_STEPS = (1, 20, 60, 120, 200)  # the unroll lengths the paper reports
# External agents' rows: the prefix keeps them apart from (never over) the paper's rows.
EXTERNAL_PREFIX = "ext-"
_EXTERNAL_TAG = re.compile(r"[a-z0-9][a-z0-9_.-]*")


class UnknownPolicy(UserError, ValueError):
    pass


@dataclass(frozen=True)
class PolicyId:
    kind: str  # one of KINDS
    steps: int | None = None  # GRU unroll length T
    tag: str | None = None  # an external agent's name
    particles: int | None = None  # drdv-pf: a particle count other than the default (None: the default)

    @property
    def name(self) -> str:
        if self.kind == "external":
            return EXTERNAL_PREFIX + self.tag
        if self.kind == "drdv-pf" and self.particles is not None:
            return f"drdv-pf{self.particles}"
        return f"gru{self.steps}" if self.kind == "gru" else self.kind

    @property
    def label(self) -> str:
        if self.kind == "drdv":
            return "DR/DV"
        if self.kind == "drdv-pf":
            suffix = "" if self.particles is None else f" ({self.particles})"
            return "DR/DV + filter" + suffix  # as short as the other rows: the tables fit 80 columns
        if self.kind == "mlp":
            return "RL"
        if self.kind == "external":
            return f"{self.tag} (external)"
        return f"Meta-RL {self.steps} step" + ("" if self.steps == 1 else "s")

    @property
    def learned(self) -> bool:
        """Trained by gnc-meta train (a policy.pt in its row)."""
        return self.kind in ("mlp", "gru")


def parse_policy(text: str) -> PolicyId:
    """'drdv' | 'drdv-pf' | 'drdv-pf<N>' (N >= 1 particles) | 'mlp' | 'gru<T>' (T >= 1) |
    'ext-<name>' -> PolicyId. 'drdv-pf<N>' with the default count is the 'drdv-pf' row itself."""
    name = text.strip().lower()
    if name in ("drdv", "drdv-pf", "mlp"):
        return PolicyId(name)
    match = re.fullmatch(r"drdv-pf(-?\d+)", name)
    if match:
        particles = int(match.group(1))
        check_particles(particles)  # one line for 0 or a negative count
        return PolicyId("drdv-pf", particles=None if particles == DEFAULT_PARTICLES else particles)
    match = re.fullmatch(r"gru(\d+)", name)
    if match and int(match.group(1)) >= 1:
        return PolicyId("gru", int(match.group(1)))
    tag = name[len(EXTERNAL_PREFIX):]
    if name.startswith(EXTERNAL_PREFIX) and _EXTERNAL_TAG.fullmatch(tag):
        return PolicyId("external", tag=tag)
    raise UnknownPolicy(f"unknown policy {text!r}; use drdv, drdv-pf (drdv-pf<N>: N particles), mlp or gru<T> with T >= 1 "
                        f"(e.g. gru20), "
                        f"or {EXTERNAL_PREFIX}<name> for an agent evaluated with --policy-file")


def external_policy(name: str) -> PolicyId:
    """The row of an external agent called `name` (a file stem, say): lower case, characters
    other than letters, digits, '_', '.' and '-' replaced by '-'."""
    tag = re.sub(r"[^a-z0-9_.-]", "-", name.strip().lower()).lstrip("_.-")
    if not tag:
        raise UnknownPolicy(f"cannot make a row name from {name!r}; name the file with letters or digits")
    return PolicyId("external", tag=tag)


def policy_names(names) -> list[str]:
    """The names among `names` (directory names, say) that are policies, in table order."""
    found = set()
    for name in names:
        try:
            found.add(parse_policy(name).name)
        except UnknownPolicy:
            continue
    return sorted(found, key=sort_key)


def sort_key(name: str) -> tuple[int, int, str]:
    """Table order: the order of KINDS (DR/DV, RL, meta-RL by unroll length, external agents by name)."""
    pid = parse_policy(name)
    if pid.kind not in KINDS:  # a kind added to PolicyId but not here
        raise ValueError(f"policy kind {pid.kind!r} has no place in the tables' order; add it to "
                         f"gnc_meta.guidance.catalog.KINDS (now {', '.join(KINDS)})")
    particles = pid.particles or (DEFAULT_PARTICLES if pid.kind == "drdv-pf" else 0)  # filter rows by count
    return KINDS.index(pid.kind), pid.steps or particles, pid.tag or ""
