"""Keypoint-constrained trajectory replay (paper, "Keypoint-constrained Trajectory Replay"), written once.

Poses are 4x4 homogeneous matrices (world frame unless a name says ``_local``); trajectories are
``(N, 4, 4)`` arrays. Keypoints are in the object's own (canonical) frame.

Grasp segment: the end-effector trajectory expressed in the source object's initial frame
(``T_init^-1 @ tau_g``) is shifted by the affording-point offset ``x_aff' - x_aff`` (in that frame) and
mapped into the world by the new object's pose ``T'``.

Skill segment: the function point's frame (its position, the grasped object's orientation) is derived
from the end-effector poses through the fixed end-effector-to-function-point transform of the grasp;
expressed in a reference frame, shifted by ``x_fun' - x_fun`` when the reference is the object's
initial frame (the paper's literal formula), mapped by the reference's new pose, and converted back to
end-effector poses through the *new* grasp's end-effector-to-function-point transform. When the skill
acts on a goal object that does not move with the manipulated one (every task here), the reference is
the goal's pose: the function point then repeats its path relative to the goal, which is the paper's
stated assumption ("the trajectories of the function point relative to the goal object remain similar").
"""

from __future__ import annotations

from typing import Literal

import numpy as np

SkillReference = Literal["goal", "object"]


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (or a stack of them)."""
    pose = np.asarray(pose, dtype=float)
    rotation_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    out = np.zeros_like(pose)
    out[..., :3, :3] = rotation_t
    out[..., :3, 3] = -(rotation_t @ pose[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def translate_local(poses: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Add ``delta`` to the translation of every pose (``[tau]_local - x + x'``)."""
    out = np.array(poses, dtype=float, copy=True)
    out[..., :3, 3] += np.asarray(delta, dtype=float)
    return out


def point_frame(position: np.ndarray, orientation: np.ndarray | None = None) -> np.ndarray:
    """A frame at ``position`` with the given 3x3 orientation (identity by default)."""
    frame = np.eye(4)
    frame[:3, :3] = np.eye(3) if orientation is None else orientation
    frame[:3, 3] = position
    return frame


def transfer_grasp_segment(
    ee_world: np.ndarray, object_init: np.ndarray, x_aff: np.ndarray, x_aff_new: np.ndarray, object_new: np.ndarray
) -> np.ndarray:
    """``tau_g' = T' @ ([T_init^-1 @ tau_g] - x_aff + x_aff')``."""
    local = invert(object_init) @ np.asarray(ee_world, dtype=float)
    return np.asarray(object_new, dtype=float) @ translate_local(local, np.asarray(x_aff_new) - np.asarray(x_aff))


def ee_to_function_point(ee_at_grasp_local: np.ndarray, x_fun: np.ndarray) -> np.ndarray:
    """``T_ee^fun``: the function point's frame (object orientation) seen from the end effector at the grasp.

    ``ee_at_grasp_local`` is the end-effector pose in the object's frame while it holds the object,
    which stays fixed for the whole skill because the object is rigidly held.
    """
    return invert(ee_at_grasp_local) @ point_frame(x_fun)


def transfer_skill_segment(
    ee_world: np.ndarray,
    ee_to_fun: np.ndarray,
    ee_to_fun_new: np.ndarray,
    reference_init: np.ndarray,
    reference_new: np.ndarray,
    x_fun: np.ndarray | None = None,
    x_fun_new: np.ndarray | None = None,
) -> np.ndarray:
    """``tau_s' = [T' @ ([T_ref^-1 @ tau_s @ T_ee^fun] (- x_fun + x_fun'))] @ (T_ee^fun')^-1``.

    With ``x_fun``/``x_fun_new`` given (the paper's literal formula, reference = the object's initial
    pose), the function-point path is shifted by their offset in the reference frame; with a goal
    reference they are left out, since the function point must repeat its path relative to the goal.
    """
    fun_world = np.asarray(ee_world, dtype=float) @ ee_to_fun
    fun_local = invert(reference_init) @ fun_world
    if x_fun is not None and x_fun_new is not None:
        fun_local = translate_local(fun_local, np.asarray(x_fun_new) - np.asarray(x_fun))
    return np.asarray(reference_new, dtype=float) @ fun_local @ invert(ee_to_fun_new)


def carry_tilt_on(ee_world: np.ndarray, ee_to_fun: np.ndarray, direction_local: np.ndarray,
                  tilt_deg: float) -> np.ndarray:
    """Skill end-effector poses whose held object tilts on, toward ``direction_local`` (object frame,
    horizontal), until its vertical axis leans ``tilt_deg`` from the world's at the skill's peak.

    Each function-point frame is turned about the function point itself, by the missing tilt times the
    share of the peak the source's own tilt has reached at that step: the function point keeps its path
    relative to the goal and the extra tilt grows with the source's. Unchanged where the skill already
    tilts that far (or does not tilt at all).
    """
    from scipy.spatial.transform import Rotation

    fun = np.asarray(ee_world, dtype=float) @ ee_to_fun
    tilt = np.degrees(np.arccos(np.clip(fun[:, 2, 2], -1.0, 1.0)))
    peak = float(tilt.max()) if len(tilt) else 0.0
    extra = float(tilt_deg) - peak
    if extra <= 0.0 or peak < 1.0:
        return np.asarray(ee_world, dtype=float)
    axis = np.cross([0.0, 0.0, 1.0], np.asarray(direction_local, dtype=float))
    axis /= np.linalg.norm(axis)
    turns = np.tile(np.eye(4), (len(fun), 1, 1))
    turns[:, :3, :3] = Rotation.from_rotvec(np.radians(extra * tilt / peak)[:, None] * axis).as_matrix()
    return fun @ turns @ invert(ee_to_fun)
