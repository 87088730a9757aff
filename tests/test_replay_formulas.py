"""The replay formulas on synthetic cases with known answers: identity, pure translation, pure rotation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from affordgen_ops.trajectories.replay import (
    ee_to_function_point,
    invert,
    point_frame,
    transfer_grasp_segment,
    transfer_skill_segment,
)

RNG = np.random.default_rng(0)


def _pose(rotvec: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = translation
    return pose


def _trajectory(n: int = 12) -> np.ndarray:
    return np.stack([_pose(RNG.normal(size=3) * 0.3, RNG.normal(size=3) * 0.2) for _ in range(n)])


OBJECT_INIT = _pose(np.array([0, 0, 0.7]), np.array([0.1, -0.05, 0.0]))
X_AFF = np.array([-0.06, 0.0, 0.05])
X_FUN = np.array([0.08, 0.0, 0.09])


def test_invert_round_trips() -> None:
    poses = _trajectory()
    assert np.allclose(invert(poses) @ poses, np.eye(4))


def test_grasp_identity_mesh_and_pose_gives_the_source_back() -> None:
    tau = _trajectory()
    assert np.allclose(transfer_grasp_segment(tau, OBJECT_INIT, X_AFF, X_AFF, OBJECT_INIT), tau)


def test_grasp_pure_translation_of_the_object_translates_the_segment() -> None:
    tau = _trajectory()
    shift = _pose(np.zeros(3), np.array([0.05, 0.12, 0.0]))
    out = transfer_grasp_segment(tau, OBJECT_INIT, X_AFF, X_AFF, shift @ OBJECT_INIT)
    assert np.allclose(out, shift @ tau)


@pytest.mark.parametrize("yaw", [np.pi / 2, np.pi, -0.4])
def test_grasp_pure_rotation_of_the_object_rotates_the_segment(yaw: float) -> None:
    tau = _trajectory()
    spin = _pose(np.array([0, 0, yaw]), np.zeros(3))
    out = transfer_grasp_segment(tau, OBJECT_INIT, X_AFF, X_AFF, spin @ OBJECT_INIT)
    assert np.allclose(out, spin @ tau)


def test_grasp_follows_the_affording_point_offset_in_the_object_frame() -> None:
    tau = _trajectory()
    delta = np.array([0.02, -0.01, 0.03])
    out = transfer_grasp_segment(tau, OBJECT_INIT, X_AFF, X_AFF + delta, OBJECT_INIT)
    assert np.allclose(out[:, :3, :3], tau[:, :3, :3])
    assert np.allclose(out[:, :3, 3] - tau[:, :3, 3], OBJECT_INIT[:3, :3] @ delta)


def _grasp_local() -> np.ndarray:
    return _pose(np.array([np.pi, 0, 0.2]), X_AFF + [0, 0, 0.01])


def test_function_point_transform_puts_the_point_where_the_object_has_it() -> None:
    grasp_local = _grasp_local()
    ee_to_fun = ee_to_function_point(grasp_local, X_FUN)
    object_world = _pose(np.array([0.1, 0.2, 0.3]), np.array([0.3, 0.1, 0.2]))
    ee_world = object_world @ grasp_local
    assert np.allclose((ee_world @ ee_to_fun)[:3, 3], object_world[:3, :3] @ X_FUN + object_world[:3, 3])
    assert np.allclose((ee_world @ ee_to_fun)[:3, :3], object_world[:3, :3])


def test_skill_identity_gives_the_source_back() -> None:
    tau = _trajectory()
    ee_to_fun = ee_to_function_point(_grasp_local(), X_FUN)
    goal = _pose(np.zeros(3), np.array([0.4, 0.0, 0.0]))
    assert np.allclose(transfer_skill_segment(tau, ee_to_fun, ee_to_fun, goal, goal), tau)
    literal = transfer_skill_segment(tau, ee_to_fun, ee_to_fun, OBJECT_INIT, OBJECT_INIT, X_FUN, X_FUN)
    assert np.allclose(literal, tau)


def test_skill_keeps_the_function_point_path_relative_to_the_goal_on_a_new_mesh() -> None:
    tau = _trajectory()
    grasp_local = _grasp_local()
    ee_to_fun = ee_to_function_point(grasp_local, X_FUN)
    x_aff_new, x_fun_new = X_AFF + [0.01, 0.0, -0.02], X_FUN + [0.03, 0.0, 0.02]
    grasp_local_new = grasp_local.copy()
    grasp_local_new[:3, 3] += x_aff_new - X_AFF
    ee_to_fun_new = ee_to_function_point(grasp_local_new, x_fun_new)
    goal = _pose(np.array([0, 0, 0.3]), np.array([0.4, 0.1, 0.0]))
    out = transfer_skill_segment(tau, ee_to_fun, ee_to_fun_new, goal, goal)
    assert np.allclose(out @ ee_to_fun_new, tau @ ee_to_fun)  # same function-point frames in the world


def test_skill_pure_translation_and_rotation_of_the_reference_move_the_segment_rigidly() -> None:
    tau = _trajectory()
    ee_to_fun = ee_to_function_point(_grasp_local(), X_FUN)
    goal = _pose(np.zeros(3), np.array([0.4, 0.0, 0.0]))
    for motion in (_pose(np.zeros(3), np.array([0.0, 0.1, 0.0])), _pose(np.array([0, 0, 0.8]), np.zeros(3))):
        out = transfer_skill_segment(tau, ee_to_fun, ee_to_fun, goal, motion @ goal)
        assert np.allclose(out, motion @ tau)


def test_skill_literal_formula_shifts_by_the_function_point_offset() -> None:
    tau = _trajectory()
    ee_to_fun = ee_to_function_point(_grasp_local(), X_FUN)
    delta = np.array([0.0, 0.02, 0.01])
    out = transfer_skill_segment(tau, ee_to_fun, ee_to_fun, OBJECT_INIT, OBJECT_INIT, X_FUN, X_FUN + delta)
    assert np.allclose((out @ ee_to_fun)[:, :3, 3] - (tau @ ee_to_fun)[:, :3, 3], OBJECT_INIT[:3, :3] @ delta)
    assert np.allclose(point_frame(np.ones(3))[:3, 3], 1.0)
