"""The seven task environments on the CPU simulator (software Vulkan): create, reset, reset to a pose, score.

Each task runs on a stand-in mesh of its category (``sim.fixtures``: known shapes, known keypoints,
a fast convex decomposition) so the module needs no mesh library; the physics tests put objects into
success states by hand and check that the simulator keeps them there and the task scores them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from affordgen_ops.conventions import TASKS
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim import camera as cam
from affordgen_ops.sim.assets import fixture_asset
from affordgen_ops.sim.convex import DecompositionConfig
from affordgen_ops.sim.scene import TablePose, pose_matrix

pytestmark = pytest.mark.sim

FAST = DecompositionConfig(resolution=500, mcts_iterations=30, max_convex_hull=16)


@pytest.fixture(scope="module")
def asset_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("sim_assets")


@pytest.fixture(scope="module")
def envs(asset_dir):
    """One environment per task, built once for the module."""
    from affordgen_ops.sim import make_env

    built = {task: make_env(task, fixture_asset(spec.category, asset_dir, FAST)) for task, spec in TASKS.items()}
    yield built
    for env in built.values():
        env.close()


@pytest.mark.parametrize("task", list(TASKS))
def test_task_resets_within_its_range_and_scores(envs, task):
    env = envs[task]
    u = env.unwrapped
    obs, info = env.reset(seed=3)
    assert obs.shape[0] == 1 and np.all(np.isfinite(obs.cpu().numpy()))
    assert not bool(info["success"][0])
    for region, start in zip(u._object_regions(), u.object_poses0, strict=True):
        assert region.contains(TablePose.from_matrix(start)), (task, TablePose.from_matrix(start))
    for _ in range(5):
        env.step(None)
    verdict = u.evaluate_state()
    assert not verdict.success and verdict.failed()
    assert set(verdict.checks) <= set(env.unwrapped.evaluate())


@pytest.mark.parametrize("task", list(TASKS))
def test_task_resets_to_an_exact_pose(envs, task):
    env = envs[task]
    u = env.unwrapped
    given = [
        TablePose(
            r.center[0] + 0.01,
            r.center[1] - 0.02,
            (r.pose_range.yaw_min_deg + r.pose_range.yaw_max_deg) / 2 + r.yaw_offset_deg + 7.0,
        )
        for r in u._object_regions()
    ]
    key = "object_poses" if len(given) > 1 else "object_pose"
    env.reset(seed=0, options={key: given if len(given) > 1 else given[0]})
    for i, pose in enumerate(given):
        now = TablePose.from_matrix(u.object_matrix(i))
        assert (now.x, now.y) == pytest.approx((pose.x, pose.y), abs=1e-5)
        assert (now.yaw_deg - pose.yaw_deg + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-3)
    for _ in range(10):
        env.step(None)
    for i, pose in enumerate(given):  # it rests where it was put
        now = u.object_matrix(i)
        assert np.linalg.norm(now[:2, 3] - [pose.x, pose.y]) < 0.005
        assert now[2, 2] > np.cos(np.radians(3))


def test_same_seed_same_start(envs):
    u = envs["mug-hang"].unwrapped
    starts = []
    for seed in (11, 11, 12):
        envs["mug-hang"].reset(seed=seed)
        starts.append(u.object_poses0[0])
    np.testing.assert_allclose(starts[0], starts[1])
    assert not np.allclose(starts[0], starts[2])


def test_every_hull_is_cooked_and_the_object_has_its_mass(envs):
    import sapien.physx as physx

    from affordgen_ops.sim.convex import convex_parts

    u = envs["mug-hang"].unwrapped
    body = u.objects[0]._objs[0].find_component_by_type(physx.PhysxRigidDynamicComponent)
    _, hulls = convex_parts(u.object_asset.mesh_path, u.object_asset.decomposition)
    assert len(body.collision_shapes) == len(hulls) > 1
    assert body.mass == pytest.approx(u.object_asset.mass, rel=1e-3)


def test_the_mesh_is_an_option_at_reset(envs, asset_dir):
    from affordgen_ops.sim.assets import asset_from_canonical
    from affordgen_ops.sim.fixtures import mug

    env = envs["mug-pour"]
    u = env.unwrapped
    before = u.object_asset.identity
    small = mug()
    small.mesh.apply_scale(0.8)
    path = asset_dir / "small_mug.obj"
    small.mesh.export(path)
    other = asset_from_canonical(path, "mug", {k: v * 0.8 for k, v in small.keypoints.items()}, decomposition=FAST)
    _, info = env.reset(seed=0, options={"object_asset": other})
    assert info["reconfigure"] and u.object_asset.identity != before
    extent = np.ptp(u.objects[0].get_first_collision_mesh().vertices, axis=0)
    assert extent[2] == pytest.approx(0.8 * 0.09, abs=0.005)
    with pytest.raises(AffordGenError, match="simulates a mug"):
        env.reset(options={"object_asset": fixture_asset("knife", asset_dir, FAST)})


def test_a_task_refuses_another_category(asset_dir):
    from affordgen_ops.sim import make_env

    with pytest.raises(AffordGenError, match="simulates a mug, not a teapot"):
        make_env("mug-hang", fixture_asset("teapot", asset_dir, FAST))
    with pytest.raises(AffordGenError, match="unknown task"):
        make_env("mug-juggle")


def _hanging_pose(u) -> np.ndarray:
    """The mug upright, its loop around the prong at mid-length, the loop's top just on the prong."""
    base, tip = u.prong_world()
    along = tip - base
    yaw = np.arctan2(along[1], along[0]) - np.pi / 2  # canonical loop axis (+y) along the prong
    hole = u.object_asset.keypoint("handle_hole")
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    target = base + 0.45 * along - np.array([0.0, 0.0, 0.012])
    m[:3, 3] = target - m[:3, :3] @ hole
    return m


def test_a_mug_put_on_the_prong_hangs_and_succeeds(envs):
    """The decomposition keeps the handle's hole open: the mug hangs from the prong by its handle."""
    env = envs["mug-hang"]
    u = env.unwrapped
    env.reset(seed=0, options={"object_pose": _hanging_pose(u)})
    for _ in range(80):  # 4 s
        env.step(None)
    verdict = u.evaluate_state()
    assert verdict.success, verdict
    assert u.object_matrix()[2, 3] > 0.05  # off the table, hanging


def test_a_mug_dropped_beside_the_rack_fails(envs):
    env = envs["mug-hang"]
    u = env.unwrapped
    pose = _hanging_pose(u)
    pose[1, 3] -= 0.12  # beside the prong
    env.reset(seed=0, options={"object_pose": pose})
    for _ in range(40):
        env.step(None)
    verdict = u.evaluate_state()
    assert not verdict.success and "threaded" in verdict.failed()


def test_shoes_placed_on_the_shelf_succeed(envs):
    env = envs["shoe-organize"]
    u = env.unwrapped
    yaw = np.degrees(np.arctan2(u.goal_matrix()[1, 1], u.goal_matrix()[0, 1]))  # toes into the rack
    sole = u.object_asset.keypoint("sole_center")
    poses = []
    for slot in u.place_targets():
        m = TablePose(0.0, 0.0, yaw).matrix()
        m[:3, 3] = slot + [0.0, 0.0, 0.004] - m[:3, :3] @ sole
        poses.append(m)
    env.reset(seed=0, options={"object_poses": poses})
    for _ in range(30):
        env.step(None)
    assert u.evaluate_state().success
    env.reset(seed=0, options={"object_poses": [poses[0], TablePose(0.0, -0.3, 0.0)]})
    for _ in range(10):
        env.step(None)
    verdict = u.evaluate_state()
    assert not verdict.success and "shoe1_on_shelf" in verdict.failed()


def test_workspace_point_cloud(envs):
    env = envs["mug-hang"]
    u = env.unwrapped
    env.reset(seed=2)
    pc = u.workspace_point_cloud()
    assert pc.xyz.shape == (cam.NUM_POINTS, 3) and pc.xyz.dtype == np.float32
    assert pc.rgb.shape == (cam.NUM_POINTS, 3) and pc.segment.shape == (cam.NUM_POINTS,)
    assert {cam.SEGMENT_ROBOT, cam.SEGMENT_OBJECT, cam.SEGMENT_GOAL} <= set(np.unique(pc.segment).tolist())
    assert np.all(pc.xyz[:, 2] >= cam.DEFAULT_CROP.lower[2])  # the table top is cropped away
    assert np.all(pc.xyz <= np.array(cam.DEFAULT_CROP.upper))
    # object points lie on the mug: within its bounding sphere around its pose
    obj = u.object_matrix()
    mesh = u.object_asset.load_mesh()
    center = obj[:3, :3] @ mesh.bounding_sphere.primitive.center + obj[:3, 3]
    dist = np.linalg.norm(pc.xyz[pc.segment == cam.SEGMENT_OBJECT] - center, axis=1)
    assert np.all(dist <= mesh.bounding_sphere.primitive.radius + 0.01)
    again = u.workspace_point_cloud()
    np.testing.assert_array_equal(again.xyz, pc.xyz)  # same state, same cloud


def test_pose_helpers_round_trip():
    from affordgen_ops.sim.scene import matrix_to_pq

    m = TablePose(0.1, -0.2, 37.0).matrix(0.05)
    p, q = matrix_to_pq(m)
    np.testing.assert_allclose(pose_matrix(p, q), m, atol=1e-12)
    assert TablePose.from_matrix(m).yaw_deg == pytest.approx(37.0)


def test_pointcloud_observations(asset_dir):
    from affordgen_ops.sim import make_env

    env = make_env("knife-cut", fixture_asset("knife", asset_dir, FAST), obs_mode="pointcloud")
    try:
        obs, _ = env.reset(seed=0)
        assert obs["pointcloud"]["xyz"].shape == (1, cam.NUM_POINTS, 3)
        assert obs["pointcloud"]["segment"].shape == (1, cam.NUM_POINTS)
        obs, *_ = env.step(env.action_space.sample() * 0)
        assert obs["pointcloud"]["xyz"].shape == (1, cam.NUM_POINTS, 3) and "qpos" in obs["agent"]
    finally:
        env.close()
