"""Batched lander simulators."""
