"""gnc-meta: adaptive guidance with reinforcement meta-learning, reproduced."""

__version__ = "0.1.0"
