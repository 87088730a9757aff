"""One training frame from its parts: crop to the task's workspace box, farthest-point sample 1024 points.

The same two steps turn the environment camera's cloud into the policy's observation at evaluation
(``observation_from_camera``) and the synthesised cloud into a training frame (``assemble_frame``), so
training and closed-loop inputs go through one code path (``sim.camera.farthest_points``, fpsample,
deterministic from the first point). A frame with fewer surviving points than asked repeats them
cyclically up to the count, because DP3's encoder takes a fixed number of points.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from affordgen_ops.episodes.pinhole import Pinhole
from affordgen_ops.episodes.raycast import RenderedView
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.camera import DEFAULT_CROP, NUM_POINTS, SEGMENT_GOAL, WorkspaceCrop, farthest_points

#: A goal point this much (m) behind the rendered robot or object along its pixel's ray is hidden by it.
GOAL_OCCLUSION_MARGIN_M = 0.01


@cache
def _float32_bounds(crop: WorkspaceCrop) -> tuple[np.ndarray, np.ndarray]:
    """The box's bounds as float32 that a float32 coordinate passes exactly when it passes the float64 bound
    (the least float32 >= lower, the greatest <= upper): comparing float32 points without upcasting them."""
    lower, upper = np.asarray(crop.lower), np.asarray(crop.upper)
    lo, hi = lower.astype(np.float32), upper.astype(np.float32)
    lo = np.where(lo < lower, np.nextafter(lo, np.float32(np.inf)), lo)
    hi = np.where(hi > upper, np.nextafter(hi, np.float32(-np.inf)), hi)
    return lo, hi


def crop_mask(xyz: np.ndarray, crop: WorkspaceCrop = DEFAULT_CROP) -> np.ndarray:
    """Points inside the workspace box (the table top and the background are outside it)."""
    xyz = np.asarray(xyz)
    lower, upper = _float32_bounds(crop) if xyz.dtype == np.float32 else (np.asarray(crop.lower),
                                                                           np.asarray(crop.upper))
    inside = (xyz >= lower) & (xyz <= upper)
    return inside[:, 0] & inside[:, 1] & inside[:, 2]


def farthest_indices(xyz: np.ndarray, num_points: int) -> np.ndarray:
    """``sim.camera.farthest_points``: the one sampler of training frames and closed-loop observations."""
    return farthest_points(xyz, num_points)


def sample_points(
    xyz: np.ndarray, segment: np.ndarray, num_points: int = NUM_POINTS, crop: WorkspaceCrop = DEFAULT_CROP
) -> tuple[np.ndarray, np.ndarray]:
    """Crop, then ``num_points`` farthest points (cyclically repeated when fewer survive), with their labels."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    segment = np.asarray(segment, dtype=np.uint8).reshape(-1)
    keep = crop_mask(xyz, crop)
    xyz, segment = xyz[keep], segment[keep]
    if len(xyz) == 0:
        raise AffordGenError("no point of the frame lies inside the workspace box")
    idx = farthest_indices(xyz, num_points)
    if len(idx) < num_points:
        idx = np.resize(idx, num_points)
    return np.ascontiguousarray(xyz[idx], dtype=np.float32), segment[idx]


def observation_from_camera(
    xyz: np.ndarray, segment: np.ndarray | None = None, num_points: int = NUM_POINTS,
    crop: WorkspaceCrop = DEFAULT_CROP,
) -> np.ndarray:
    """The policy's (num_points, 3) float32 observation from a camera cloud in the world frame (the
    environment's ``workspace_point_cloud().xyz`` or a raw ``render_camera`` cloud): exactly the training
    path's crop and sampling."""
    labels = np.zeros(len(np.asarray(xyz).reshape(-1, 3)), np.uint8) if segment is None else segment
    return sample_points(xyz, labels, num_points, crop)[0]


def visible_goal(goal_xyz: np.ndarray, view: RenderedView, camera: Pinhole,
                 margin: float = GOAL_OCCLUSION_MARGIN_M) -> np.ndarray:
    """Mask of the goal points not hidden behind the rendered robot or object in ``view``."""
    if len(goal_xyz) == 0:
        return np.zeros(0, dtype=bool)
    u, v, z = camera.project(goal_xyz)
    col, row = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    inside = (z > 0) & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    keep = np.ones(len(goal_xyz), dtype=bool)
    distance = np.linalg.norm(goal_xyz[inside] - camera.eye, axis=1)
    keep[inside] = ~(view.depth_at(row[inside], col[inside]) < distance - margin)
    return keep


def assemble_frame(
    view: RenderedView, goal_xyz: np.ndarray, camera: Pinhole, num_points: int = NUM_POINTS,
    crop: WorkspaceCrop = DEFAULT_CROP, occlude_goal: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The rendered robot and object points plus the goal's points (hidden ones dropped when
    ``occlude_goal``), cropped and sampled: ((num_points, 3) float32, (num_points,) uint8 labels)."""
    goal_xyz = np.asarray(goal_xyz, dtype=np.float32).reshape(-1, 3)
    if occlude_goal:
        goal_xyz = goal_xyz[visible_goal(goal_xyz, view, camera)]
    xyz = np.concatenate([view.xyz, goal_xyz])
    segment = np.concatenate([view.segment, np.full(len(goal_xyz), SEGMENT_GOAL, np.uint8)])
    return sample_points(xyz, segment, num_points, crop)
