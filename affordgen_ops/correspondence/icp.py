"""The fine stage (``refine="icp"``): the source's surface around a keypoint fitted to the target's by ICP, used
only for keypoints whose patch ICP can place back on the source itself.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.correspondence.config import CorrespondenceConfig
from affordgen_ops.correspondence.source import PreparedSource
from affordgen_ops.sidecar import transform_points


def refine_icp(source_points: np.ndarray, keypoint: np.ndarray, estimate: np.ndarray, target_points: np.ndarray,
               scale: float, source_diagonal: float, config: CorrespondenceConfig) -> np.ndarray:
    """Move ``estimate`` with the rigid ICP fit of the source patch around ``keypoint`` onto the target surface.

    The patch is first scaled by the ratio of bounding spheres and placed so that the keypoint sits on the
    estimate; a fit that moves the estimate further than the patch radius is not trusted.
    """
    import open3d as o3d

    radius = config.refine_radius * source_diagonal
    patch = source_points[np.linalg.norm(source_points - keypoint, axis=1) < radius]
    if len(patch) < 20:
        return estimate
    placed = estimate + (patch - keypoint) * scale
    t_radius = radius * scale
    near = target_points[np.linalg.norm(target_points - estimate, axis=1) < 2.0 * t_radius]
    if len(near) < 20:
        return estimate
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(placed))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(near))
    fit = o3d.pipelines.registration.registration_icp(
        src, tgt, 0.5 * t_radius, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
    refined = transform_points(np.asarray(fit.transformation), estimate[None])[0]
    if fit.fitness < 0.3 or np.linalg.norm(refined - estimate) > t_radius:
        return estimate
    return refined


def icp_can_place(source: PreparedSource, name: str, config: CorrespondenceConfig) -> bool:
    """Whether the ICP stage can locate keypoint ``name``: shift its patch on the source by a few known offsets
    (3 % of the diagonal, fixed directions from the seed) and fit it back onto the source itself.

    A patch whose surface is the same along some direction (a tube, a flat) does not come back along it, and
    on a target ICP would slide the estimate along that direction by whatever the fit prefers; such a
    keypoint keeps its feature vote. Decided on the source alone, once, so every target is treated alike.
    """
    key = (name, config.refine_radius, config.refine_check, config.seed)
    if key not in source.icp_observable:
        lo, hi = source.samples.min(0), source.samples.max(0)
        diagonal = float(np.linalg.norm(hi - lo))
        keypoint = source.keypoints[name]
        directions = np.random.default_rng(config.seed).normal(size=(6, 3))
        shifts = 0.03 * diagonal * directions / np.linalg.norm(directions, axis=1, keepdims=True)
        recovered = []
        for shift in shifts:
            back = refine_icp(source.samples, keypoint, keypoint + shift, source.samples, 1.0, diagonal, config)
            recovered.append(1.0 - np.linalg.norm(back - keypoint) / np.linalg.norm(shift))
        source.icp_observable[key] = bool(np.min(recovered) >= config.refine_check)
    return source.icp_observable[key]
