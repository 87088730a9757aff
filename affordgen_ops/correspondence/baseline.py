"""The baseline a correspondence must beat: the source keypoint copied in the size-normalised frame."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import trimesh


def copy_baseline(source_mesh: trimesh.Trimesh, source_keypoints: Mapping[str, np.ndarray],
                  target_mesh: trimesh.Trimesh, per_axis: bool = False) -> dict[str, np.ndarray]:
    """The baseline correspondence must beat: the source keypoint's position copied in the normalised frame.

    Normalised means centred on the bounding box and divided by its diagonal (``per_axis``: by each extent).
    """
    s_lo, s_hi = source_mesh.bounds
    t_lo, t_hi = target_mesh.bounds
    s_c, t_c = (s_lo + s_hi) / 2, (t_lo + t_hi) / 2
    if per_axis:
        scale = (t_hi - t_lo) / np.maximum(s_hi - s_lo, 1e-12)
    else:
        scale = np.full(3, np.linalg.norm(t_hi - t_lo) / np.linalg.norm(s_hi - s_lo))
    return {k: t_c + (np.asarray(v, dtype=float) - s_c) * scale for k, v in source_keypoints.items()}
