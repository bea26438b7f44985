"""PPO training of the learned policies (ppo.py: the update; train.py: the loop and its files)."""

LEGACY_TRAIN = {"gru_init": "stacked"}
"""TrainConfig fields added since a checkpoint or manifest was written whose new default differs
from what it was trained with: one without them trained this way. Here, not in train.py, so
that `gnc-meta table` reads manifests without importing torch."""
