"""The episode stage's parts on hand-made inputs with known answers: the ray caster (a box where it should
be, a nearer box hiding a farther one), the goal-frame replay indices, the goal's move, sampling (count,
segments, crop) and bad input. No simulator: these run in seconds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from affordgen_ops.episodes.assemble import assemble_frame, observation_from_camera, sample_points
from affordgen_ops.episodes.goal_replay import GoalPoints, source_frame_indices
from affordgen_ops.episodes.pinhole import Pinhole
from affordgen_ops.episodes.raycast import DepthRenderer
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.camera import (
    DEFAULT_CROP,
    FRONT_CAMERA,
    NUM_POINTS,
    SEGMENT_GOAL,
    SEGMENT_OBJECT,
    SEGMENT_ROBOT,
)


def _box(size: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(size, size, size))


def _at(p) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = p
    return m


@pytest.fixture(scope="module")
def renderer() -> DepthRenderer:
    r = DepthRenderer(Pinhole(FRONT_CAMERA))
    for key, size in (("small", 0.05), ("big", 0.2)):
        box = _box(size)
        r.add_mesh(key, box.vertices, box.faces)
    return r


def test_the_camera_looks_where_its_spec_says():
    camera = Pinhole(FRONT_CAMERA)
    u, v, z = camera.project(np.asarray([FRONT_CAMERA.target]))
    assert u[0] == pytest.approx(FRONT_CAMERA.width / 2) and v[0] == pytest.approx(FRONT_CAMERA.height / 2)
    assert z[0] == pytest.approx(np.linalg.norm(np.subtract(FRONT_CAMERA.target, FRONT_CAMERA.eye)))
    up = camera.project(np.asarray([np.add(FRONT_CAMERA.target, [0, 0, 0.1])]))[1]
    assert up[0] < FRONT_CAMERA.height / 2  # world up is image up


def test_a_box_renders_on_its_visible_faces_where_it_stands(renderer: DepthRenderer):
    centre = np.array([-0.1, 0.05, 0.2])
    view = renderer.render([("small", _at(centre), SEGMENT_OBJECT)])
    assert len(view.xyz) > 100 and set(view.segment.tolist()) == {SEGMENT_OBJECT}
    local = view.xyz - centre
    assert np.all(np.abs(local) <= 0.025 + 1e-4)  # on the box
    assert np.all(np.isclose(np.abs(local).max(axis=1), 0.025, atol=1e-4))  # on its surface
    eye = Pinhole(FRONT_CAMERA).eye
    facing = eye - centre
    for axis in range(3):  # only faces turned toward the camera are seen
        hidden_side = -np.sign(facing[axis]) * 0.025
        assert not np.any(np.isclose(local[:, axis], hidden_side, atol=1e-5))
    u, v, _ = renderer.camera.project(centre[None])
    pu, pv, _ = renderer.camera.project(view.xyz)
    assert abs(pu.mean() - u[0]) < 3 and abs(pv.mean() - v[0]) < 3  # where it should be in the image


def test_a_nearer_box_hides_a_farther_one(renderer: DepthRenderer):
    camera = renderer.camera
    far_centre = np.array([-0.3, 0.0, 0.15])
    near_centre = camera.eye + 0.6 * (far_centre - camera.eye)  # on the line of sight, nearer
    alone = renderer.render([("big", _at(far_centre), SEGMENT_GOAL)])
    both = renderer.render([("big", _at(far_centre), SEGMENT_GOAL), ("small", _at(near_centre), SEGMENT_OBJECT)])
    near_pixels = both.labels == SEGMENT_OBJECT
    assert near_pixels.sum() > 50
    assert np.all(alone.labels[near_pixels] == SEGMENT_GOAL)  # the far box was there...
    far_hits = (both.segment == SEGMENT_GOAL).sum()
    assert far_hits == (alone.labels == SEGMENT_GOAL).sum() - near_pixels.sum()  # ...and is hidden there
    d_near = np.linalg.norm(both.xyz[both.segment == SEGMENT_OBJECT] - camera.eye, axis=1)
    d_far = np.linalg.norm(alone.xyz - camera.eye, axis=1)
    assert d_near.max() < d_far.min()


def test_goal_frames_replay_the_skill_and_draw_one_frame_outside():
    # source: 30 steps, skill [10, 20); new: 40 steps, skill [15, 32) (longer: clamped at the last skill frame)
    rng = np.random.default_rng(0)
    idx = source_frame_indices(40, [(15, 32)], [(10, 20)], 30, rng)
    assert list(idx[15:25]) == list(range(10, 20))  # t - t_s' + t_s
    assert list(idx[25:32]) == [19] * 7
    outside = np.r_[idx[:15], idx[32:]]
    assert len(set(outside.tolist())) == 1  # one draw per episode
    assert not 10 <= int(outside[0]) < 20
    again = source_frame_indices(40, [(15, 32)], [(10, 20)], 30, np.random.default_rng(0))
    assert np.array_equal(idx, again)  # same seed, same frames
    drawable = np.zeros(30, bool)
    drawable[25] = True  # only frame 25 shows the goal
    assert set(source_frame_indices(40, [(15, 32)], [(10, 20)], 30, rng, drawable)[:15].tolist()) == {25}
    # two objects: each skill segment replays its own source segment; a shorter one takes its first frames
    two = source_frame_indices(50, [(5, 10), (30, 34)], [(8, 12), (20, 28)], 30, rng)
    assert list(two[5:10]) == [8, 9, 10, 11, 11] and list(two[30:34]) == [20, 21, 22, 23]
    with pytest.raises(AffordGenError, match="skill segment"):
        source_frame_indices(40, [(15, 32)], [(1, 3), (10, 20)], 30, rng)


def test_goal_points_move_by_the_goal_pose_difference():
    points = np.zeros((2, 4, 3), np.float32)
    points[:, :2] = [[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]]
    segments = np.array([[SEGMENT_GOAL, SEGMENT_GOAL, SEGMENT_ROBOT, SEGMENT_ROBOT]] * 2)
    pose = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]] * 2)
    goal = GoalPoints(points, segments, pose)
    assert list(goal.counts) == [2, 2]
    quarter = np.array([0.5, 0.0, 0.1, np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # +90 deg about z
    moved = goal.at(0, quarter)
    assert np.allclose(moved, [[0.5, 0.1, 0.1], [0.3, 0.0, 0.1]], atol=1e-6)
    with pytest.raises(AffordGenError, match="no goal points"):
        GoalPoints(points, np.full((2, 4), SEGMENT_ROBOT), pose, name="demo.mcap")
    with pytest.raises(AffordGenError, match="no camera cloud"):
        GoalPoints(np.zeros((2, 0, 3)), np.zeros((2, 0)), pose, name="demo.mcap")


def test_sampling_keeps_1024_points_inside_the_workspace_with_their_segments():
    rng = np.random.default_rng(1)
    parts = {SEGMENT_ROBOT: [-0.3, 0.0, 0.4], SEGMENT_OBJECT: [0.0, 0.2, 0.1], SEGMENT_GOAL: [-0.1, -0.3, 0.1]}
    xyz = np.concatenate([rng.normal(c, 0.03, (3000, 3)) for c in parts.values()])
    labels = np.repeat(list(parts), 3000).astype(np.uint8)
    table = np.c_[rng.uniform(-0.5, 0.4, (2000, 2)), np.zeros(2000)]  # the table top: cropped away
    xyz, labels = np.concatenate([xyz, table]), np.concatenate([labels, np.zeros(2000, np.uint8)])
    points, segs = sample_points(xyz, labels)
    assert points.shape == (NUM_POINTS, 3) and points.dtype == np.float32 and segs.shape == (NUM_POINTS,)
    lo, hi = np.asarray(DEFAULT_CROP.lower), np.asarray(DEFAULT_CROP.upper)
    assert np.all((points >= lo) & (points <= hi))
    assert set(segs.tolist()) == set(parts)
    for label, centre in parts.items():  # each kept point keeps its own label
        assert np.linalg.norm(points[segs == label].mean(axis=0) - centre) < 0.02
    assert len(np.unique(points, axis=0)) == NUM_POINTS
    assert np.array_equal(observation_from_camera(xyz, labels), points)  # the evaluator's path is this one
    few, _ = sample_points(xyz[:10], labels[:10])
    assert few.shape == (NUM_POINTS, 3) and len(np.unique(few, axis=0)) == 10  # repeated up to the count
    with pytest.raises(AffordGenError, match="workspace"):
        sample_points(table[:5] - [0, 0, 1], np.zeros(5))


def test_goal_points_behind_the_rendered_object_are_dropped(renderer: DepthRenderer):
    camera = renderer.camera
    centre = np.array([-0.1, 0.0, 0.2])
    view = renderer.render([("small", _at(centre), SEGMENT_OBJECT)])
    behind = camera.eye + 1.3 * (centre - camera.eye)  # straight behind the box, seen through its middle
    beside = behind + [0.0, 0.3, 0.0]
    points, segs = assemble_frame(view, np.array([behind, beside], np.float32), camera)
    goal = points[segs == SEGMENT_GOAL]
    assert np.allclose(np.unique(goal, axis=0), [beside], atol=1e-6)
    kept, kept_segs = assemble_frame(view, np.array([behind, beside], np.float32), camera, occlude_goal=False)
    assert len(np.unique(kept[kept_segs == SEGMENT_GOAL], axis=0)) == 2


def test_bad_trajectories_files_fail_in_one_line(tmp_path: Path):
    from affordgen_ops.episodes.trajectory import iter_episodes
    from affordgen_ops.trajectories.store import EpisodeRows, write_trajectories

    def rows(observed: bool, episode: int = 0, success: bool = True) -> EpisodeRows:
        n = 6
        obs = None
        if observed:
            obs = {"qpos": np.zeros((n, 9)), "ee_pose": np.zeros((n, 7)), "gripper_width": np.zeros(n),
                   "object_pose": np.tile([0, 0, 0, 1, 0, 0, 0.0], (n, 1)),
                   "goal_pose": np.tile([0, 0, 0, 1, 0, 0, 0.0], (n, 1)), "grasped": np.zeros(n, bool),
                   "contact_goal": np.zeros(n, bool), "contact_table": np.zeros(n, bool)}
        return EpisodeRows(episode, 7, (0.0, 0.0, 0.0), "demo.mcap", ["transition_0"] * 3 + ["skill"] * 3,
                           np.zeros((n, 7)), np.ones(n), np.zeros((n, 7)), np.zeros((n, 8)), obs, success, "", "")

    good = write_trajectories(tmp_path / "good.parquet", "mug-hang", "mug_001", 0,
                              [rows(True), rows(True, 1, False)], {})
    assert len(list(iter_episodes(good, successes_only=False))) == 2
    episodes = list(iter_episodes(good, batch_rows=4))  # episodes cut across batches
    assert len(episodes) == 1 and episodes[0].skill_spans() == [(3, 6)]
    assert episodes[0].object_pose.shape == (6, 1, 7)
    planned = write_trajectories(tmp_path / "planned.parquet", "mug-hang", "mug_001", 0, [rows(False)], {})
    truncated = tmp_path / "truncated.parquet"
    truncated.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    foreign = tmp_path / "foreign.parquet"
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"x": [1, 2]}), foreign)
    for path, problem in ((planned, "NaN qpos at step 0"), (truncated, "not a readable parquet"),
                          (foreign, "not an AffordGen trajectories file")):
        with pytest.raises(AffordGenError) as info:
            list(iter_episodes(path))
        assert problem in str(info.value) and path.name in str(info.value) and "\n" not in str(info.value)


def test_the_unoccluded_draw_leaves_out_frames_where_the_source_arm_hides_the_goal():
    from types import SimpleNamespace

    from affordgen_ops.episodes.render import _drawable

    counts = np.array([200, 210, 120, 205, 0, 90, 90, 90, 215, 0])  # skill at [5, 8): the object hides the goal
    source = SimpleNamespace(goal=SimpleNamespace(counts=counts), skill_spans=[(5, 8)])
    assert np.flatnonzero(_drawable(source, "uniform")).tolist() == [0, 1, 2, 3, 5, 6, 7, 8]
    # the better-seen half of the frames outside the skill (median 205): frame 2, the arm in front, is out
    outside = ~np.isin(np.arange(10), [5, 6, 7])
    assert np.flatnonzero(_drawable(source, "unoccluded") & outside).tolist() == [1, 3, 8]
