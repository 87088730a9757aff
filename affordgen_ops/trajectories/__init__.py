"""Demonstration generation: keypoint-constrained replay, planned transitions, simulation checks."""
