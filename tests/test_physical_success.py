"""The physical success checks: on hand-built values, and on hand-built states in the real simulator.

The physical verdicts (``sim.success.physical_*``) read contacts, speeds, poses and geometry found on the
mesh, never a keypoint; each test puts the scene into a state by hand (a mug on the prong, on the table,
in the air; a teapot spilling over the cup and beside it; a knife edge-down across the food and off it;
shoes upright on the shelf and one flipped) and checks what the simulator's physics then says.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from affordgen_ops.sim.assets import fixture_asset
from affordgen_ops.sim.blade import blade_edge
from affordgen_ops.sim.convex import DecompositionConfig
from affordgen_ops.sim.scene import TablePose
from affordgen_ops.sim.success import (
    PhysicalCutState,
    PhysicalHangState,
    PhysicalPourState,
    particles_in_cup,
    physical_cut_success,
    physical_hang_success,
    physical_pour_success,
)
from affordgen_ops.sim.vessel import spilling, vessel_geometry

FAST = DecompositionConfig(resolution=500, mcts_iterations=30, max_convex_hull=16)


def rot(axis: str, deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(axis, deg, degrees=True).as_matrix()


def matrix(rotation: np.ndarray, p) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = p
    return out


# ------------------------------------------------------------------------------------------ plain values
def test_physical_hang_needs_the_rack_alone():
    good = dict(grasped=False, touching_table=False, touching_rack=True, touching_robot=False, lowest_z=0.1,
                linear_speed=0.0, angular_speed=0.0)
    assert physical_hang_success(PhysicalHangState(**good)).success
    for change, failed in (({"touching_robot": True}, "rack_alone"), ({"touching_table": True}, "off_table"),
                           ({"lowest_z": 0.0}, "off_table"), ({"grasped": True}, "released"),
                           ({"touching_rack": False}, "on_rack"), ({"linear_speed": 0.3}, "at_rest")):
        v = physical_hang_success(PhysicalHangState(**{**good, **change}))
        assert not v.success and failed in v.failed(), (change, v)


def test_particles_in_cup_counts_inside_the_wall_below_the_rim():
    cup = matrix(np.eye(3), (0.1, 0.2, 0.0))
    pts = np.array([[0.1, 0.2, 0.01], [0.13, 0.2, 0.05], [0.2, 0.2, 0.01], [0.1, 0.2, 0.2], [0.1, 0.2, -0.01]])
    np.testing.assert_array_equal(particles_in_cup(pts, cup, 0.036, 0.085), [True, True, False, False, False])
    v = physical_pour_success(PhysicalPourState(pts, 8, cup, 0.036, 0.085))
    assert not v.success and v.metrics["particles_in_cup"] == 2 and "liquid_in_cup" in v.failed()
    assert physical_pour_success(PhysicalPourState(pts[:1].repeat(4, 0), 8, cup, 0.036, 0.085)).success
    assert physical_pour_success(PhysicalPourState(np.zeros((0, 3)), 8, cup, 0.036, 0.085)).failed() == \
        ["poured", "liquid_in_cup"]


def test_vessel_spills_only_when_tilted_toward_its_spout(tmp_path):
    from affordgen_ops.sim.fixtures import teapot

    geometry = vessel_geometry(teapot().mesh, "teapot")
    assert geometry.outlets[:, 0].min() > 0.09  # the spout's end, at +x
    assert not spilling(geometry, np.eye(4))
    assert not spilling(geometry, matrix(rot("y", -40), (0, 0, 0)))  # tilted away from the spout
    assert spilling(geometry, matrix(rot("y", 50), (0, 0, 0)))  # spout down


@pytest.mark.parametrize("category", ["knife", "saw"])
def test_blade_edge_is_found_on_the_mesh(category):
    """The geometric edge passes through the fixture's true edge point, on the blade's -y side."""
    from affordgen_ops.sim.fixtures import fixture

    fx = fixture(category)
    edge = blade_edge(fx.mesh)
    truth = fx.keypoints["blade_edge_mid"]
    assert len(edge) >= 5
    assert np.linalg.norm(edge - truth, axis=1).min() < 0.006
    assert np.allclose(edge[:, 1], edge[:, 1].min(), atol=0.003)  # all along the -y edge


def test_physical_cut_needs_the_edge_across_the_food():
    edge = np.stack([np.linspace(0.0, 0.1, 11), np.full(11, -0.02), np.full(11, 0.0015)], axis=1)
    food = matrix(np.eye(3), (0.0, 0.2, 0.0))
    half = np.array([0.07, 0.035, 0.1])
    cutting = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # edge down, across the food
    pose = matrix(cutting, (0.0, 0.2, 0.1) - cutting @ edge[5])
    assert physical_cut_success(PhysicalCutState(pose, edge, [0, -1, 0], [0, 0, 1], food, half, True)).success
    lifted = pose.copy()
    lifted[2, 3] += 0.05
    v = physical_cut_success(PhysicalCutState(lifted, edge, [0, -1, 0], [0, 0, 1], food, half, False))
    assert {"contact", "edge_on_food"} <= set(v.failed())


# ------------------------------------------------------------------------------------------ real simulator

@pytest.fixture(scope="module")
def asset_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("physical_assets")


@pytest.fixture(scope="module")
def envs(asset_dir):
    from affordgen_ops.sim import make_env

    built = {task: make_env(task, fixture_asset(cat, asset_dir, FAST))
             for task, cat in (("mug-hang", "mug"), ("teapot-pour", "teapot"), ("knife-cut", "knife"),
                               ("shoe-organize", "shoe"))}
    yield built
    for env in built.values():
        env.close()


def _hanging_pose(u) -> np.ndarray:
    base, tip = u.prong_world()
    along = tip - base
    yaw = np.arctan2(along[1], along[0]) - np.pi / 2
    hole = u.object_asset.keypoint("handle_hole")
    m = matrix(rot("z", np.degrees(yaw)), (0, 0, 0))
    m[:3, 3] = base + 0.45 * along - np.array([0.0, 0.0, 0.012]) - m[:3, :3] @ hole
    return m


def _run(env, steps: int, hold=None) -> None:
    """Step the physics; ``hold`` (a 4x4) puts the object back there every step (a hand-built, held state)."""
    from mani_skill.utils.structs.pose import Pose

    from affordgen_ops.sim.scene import to_sapien

    u = env.unwrapped
    for _ in range(steps):
        if hold is not None:
            u.objects[0].set_pose(Pose.create(to_sapien(hold)))
            u.objects[0].set_linear_velocity(np.zeros(3))
            u.objects[0].set_angular_velocity(np.zeros(3))
        env.step(None)


@pytest.mark.sim
def test_mug_on_the_rack_on_the_table_and_in_the_air(envs):
    env = envs["mug-hang"]
    u = env.unwrapped
    env.reset(seed=0, options={"object_pose": _hanging_pose(u)})
    _run(env, 60)
    physical, keypoint = u.verdicts()
    assert physical.success and keypoint.success, (physical, keypoint)

    env.reset(seed=0, options={"object_pose": TablePose(-0.12, -0.12, 90.0)})
    _run(env, 20)
    physical = u.physical_verdict()
    assert not physical.success and {"on_rack", "off_table"} <= set(physical.failed())

    air = TablePose(-0.12, -0.12, 90.0).matrix(0.3)
    env.reset(seed=0, options={"object_pose": air})
    _run(env, 3)
    physical = u.physical_verdict()
    assert not physical.success and {"on_rack", "at_rest"} <= set(physical.failed()), physical


def _spout_over(u, target_xy, tilt_deg: float) -> np.ndarray:
    """The teapot turned with its spout toward +y (the cup's side), tilted, the spout's end 6 cm over ``target_xy``."""
    from affordgen_ops.sim.vessel import lowest_outlet

    r = rot("z", 90.0) @ rot("y", tilt_deg)
    m = matrix(r, (0, 0, 0))
    outlet = lowest_outlet(u.liquid.geometry, m)
    m[:3, 3] = [target_xy[0], target_xy[1], u.cup.height + 0.06] - outlet
    return m


@pytest.mark.sim
def test_liquid_lands_in_the_cup_only_when_poured_over_it(envs):
    env = envs["teapot-pour"]
    u = env.unwrapped
    env.reset(seed=0)
    rim = u.rim_center()
    over = _spout_over(u, rim[:2], 50.0)
    env.reset(seed=0, options={"object_pose": over})
    _run(env, 20, hold=over)
    v = u.physical_verdict()
    assert v.success, v
    assert v.metrics["particles_in_cup"] >= 4 and v.metrics["particles_released"] == 8

    beside = _spout_over(u, rim[:2] + [0.12, 0.0], 50.0)
    env.reset(seed=0, options={"object_pose": beside})
    _run(env, 20, hold=beside)
    v = u.physical_verdict()
    assert not v.success and v.failed() == ["liquid_in_cup"] and v.metrics["particles_in_cup"] == 0

    upright = _spout_over(u, rim[:2], 0.0)
    env.reset(seed=0, options={"object_pose": upright})
    _run(env, 10, hold=upright)
    v = u.physical_verdict()
    assert not v.success and "poured" in v.failed()


@pytest.mark.sim
def test_knife_edge_across_the_food_and_off_it(envs):
    env = envs["knife-cut"]
    u = env.unwrapped
    env.reset(seed=0)
    food = u.goal_matrix()
    edge = u.blade_edge()
    # the knife's x across the food (along food y), its edge (-y) down: the blade's plane across the long axis
    r = np.column_stack([food[:3, 1], [0.0, 0.0, 1.0], np.cross(food[:3, 1], [0.0, 0.0, 1.0])])
    mid = edge[len(edge) // 2]
    top = food[:3, 3] + [0.0, 0.0, u.food.height - 0.001]
    across = matrix(r, top - r @ mid)
    env.reset(seed=0, options={"object_pose": across})
    _run(env, 3, hold=across)
    v = u.physical_verdict()
    assert v.success, v

    off = across.copy()
    off[:3, 3] += food[:3, 0] * 0.15  # beyond the food's end
    env.reset(seed=0, options={"object_pose": off})
    _run(env, 3, hold=off)
    v = u.physical_verdict()
    assert not v.success and {"contact", "edge_on_food"} <= set(v.failed()), v


@pytest.mark.sim
def test_shoes_upright_on_the_shelf_and_one_flipped(envs):
    env = envs["shoe-organize"]
    u = env.unwrapped
    env.reset(seed=0)
    yaw = np.degrees(np.arctan2(u.goal_matrix()[1, 1], u.goal_matrix()[0, 1]))
    poses = []
    for slot in u.place_targets():
        m = TablePose(0.0, 0.0, yaw).matrix()
        m[:3, 3] = slot + [0.0, 0.0, 0.004]
        poses.append(m)
    env.reset(seed=0, options={"object_poses": poses})
    _run(env, 30)
    assert u.physical_verdict().success, u.physical_verdict()

    flipped = poses[1].copy()
    flipped[:3, :3] = flipped[:3, :3] @ rot("x", 180.0)
    flipped[2, 3] += 0.12
    env.reset(seed=0, options={"object_poses": [poses[0], flipped]})
    _run(env, 40)
    v = u.physical_verdict()
    assert not v.success and "shoe1_upright" in v.failed(), v
