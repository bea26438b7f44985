"""Registration of the Gymnasium environments gnc_meta/<Name>-v0, one per experiment.

Run on `import gnc_meta`. The entry points are strings, so registering imports neither torch
nor gnc_meta.envs: that happens at the first `gymnasium.make`.
"""

from __future__ import annotations

import gymnasium

from gnc_meta import experiments


def env_id(experiment: str) -> str:
    """gnc_meta/<Name>-v0 for an experiment name (mars -> gnc_meta/Mars-v0)."""
    return f"gnc_meta/{experiment.capitalize()}-v0"


def register_envs() -> list[str]:
    """Register gnc_meta/<Name>-v0 for every experiment; ids already registered are skipped.
    Returns the ids of all the experiments."""
    ids = []
    for name in experiments.REGISTRY:
        eid = env_id(name)
        ids.append(eid)
        if eid in gymnasium.registry:
            continue
        gymnasium.register(id=eid, entry_point="gnc_meta.envs:make_env",
                           vector_entry_point="gnc_meta.envs:make_vector_env",
                           kwargs={"experiment": name})
    return ids
