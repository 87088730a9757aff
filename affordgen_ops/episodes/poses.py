"""Poses as the recorded files store them (position + (w, x, y, z) quaternion, world frame) to 4x4."""

from __future__ import annotations

import numpy as np


def pose_matrix(p: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """4x4 from a position and a (w, x, y, z) quaternion (normalised here)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    out = np.eye(4)
    out[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    out[:3, 3] = p
    return out
