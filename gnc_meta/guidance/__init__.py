"""Guidance laws: DR/DV and the learned (MLP and GRU) policies."""
