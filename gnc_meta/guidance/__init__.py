"""Guidance laws: DR/DV and the learned (MLP and GRU) policies."""

GRU_INITS = ("stacked", "per_gate")
"""Xavier-normal draws of a GRU's weights: "stacked" over nn.GRU's whole (3H, in) and (3H, H)
matrices, one `xavier_normal_` call each (the authors' code, REFERENCE.md's PPO section);
"per_gate" over each gate's (H, in) block, as a GRU written gate by gate would (std 1.37 to
1.41 times larger for the paper's sizes)."""
GRU_INIT = "stacked"
"""The default draw. Torch-free, so that `gnc-meta table` can tell a row trained otherwise."""
