"""Demonstration generation: segments, poses, retiming, the parquet, and one small end-to-end run.

The fast tests use hand-built arrays with known answers. ``test_generate_end_to_end`` records a
knife-cutting source demonstration with the expert, generates on another knife at two poses in the
real simulator (software Vulkan in CI), and checks the parquet; ``test_cli_generate_json`` runs the
command line on a bundled knife with its sidecar's keypoints.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from affordgen_ops.conventions import TASKS
from affordgen_ops.demos import DemoError
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.scene import Region
from affordgen_ops.trajectories.plan import PlanError, retime, slerp_poses
from affordgen_ops.trajectories.poses import episode_seed, pose_coverage, sample_poses
from affordgen_ops.trajectories.replay import invert
from affordgen_ops.trajectories.source import (
    SegmentBounds,
    SourceTrajectory,
    alignment_matrix,
    demo_task_for,
    recorded_path,
    split_segments,
    table_pose_matrix,
)
from affordgen_ops.trajectories.store import EpisodeRows, read_episodes, read_trajectories, write_trajectories

REPO = Path(__file__).resolve().parent.parent


def _pose(p, yaw: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    out[:3, 3] = p
    return out


# ------------------------------------------------------------------------------------------ segments
def _synthetic_ee(object_pose: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Rest far away, move to a pre-grasp 6 cm out and rest, approach, close (still), lift, carry."""
    grasp_local = np.array([-0.09, 0.0, 0.06])
    path = [np.array([0.3, 0.3, 0.4])] * 5
    path += list(np.linspace([0.3, 0.3, 0.4], grasp_local + [-0.06, 0, 0], 20))  # transition
    path += [grasp_local + [-0.06, 0, 0]] * 3  # rest at the pre-grasp
    path += list(np.linspace(grasp_local + [-0.06, 0, 0], grasp_local, 12))  # approach
    grasp_step = len(path) - 1
    path += [grasp_local] * 10  # closing
    path += list(np.linspace(grasp_local, grasp_local + [0, 0, 0.1], 15))  # lift
    skill_start = len(path)
    path += [grasp_local + [0, 0, 0.1]] * 20
    world = np.stack([object_pose @ _pose(p) for p in path])
    return world, grasp_step, skill_start


def test_segments_start_at_the_pregrasp_rest_and_end_before_the_lift():
    obj = _pose([0.1, -0.1, 0.0], 0.7)
    ee, grasp, skill = _synthetic_ee(obj)
    b = split_segments(ee, obj, grasp, skill, len(ee))
    assert 25 <= b.approach_start <= 27  # the last rest step at the pre-grasp
    assert b.grasp_step == grasp
    assert b.grasp_end == grasp + 11  # closed (10 steps), the lift's first point still at the grasp pose
    assert (b.skill_start, b.skill_end) == (skill, len(ee))


def test_segments_without_a_rest_start_where_the_approach_is_far_enough():
    obj = _pose([0.0, 0.0, 0.0])
    grasp_local = np.array([0.0, 0.0, 0.05])
    path = list(np.linspace([0.3, 0.0, 0.05], grasp_local, 31))  # one steady motion, 1 cm per step
    grasp = len(path) - 1
    path += [grasp_local] * 5 + list(np.linspace(grasp_local, grasp_local + [0, 0, 0.1], 10)) + [grasp_local] * 5
    ee = np.stack([_pose(p) for p in path])
    b = split_segments(ee, obj, grasp, grasp + 12, len(ee))
    assert np.linalg.norm(ee[b.approach_start, :3, 3] - ee[grasp, :3, 3]) == pytest.approx(0.08, abs=0.011)


def test_segments_out_of_order_are_refused():
    ee = np.tile(np.eye(4), (10, 1, 1))
    with pytest.raises(AffordGenError, match="out of order"):
        split_segments(ee, np.eye(4), 6, 4, 10)


def test_a_relative_mesh_path_a_demo_recorded_is_found_from_elsewhere(tmp_path: Path, monkeypatch):
    """Demos recorded from the repository root name ``storage/...``; generation run from another directory
    finds it through the demo's own ancestors, and a mesh that is gone is one clear error naming the demo."""
    source = tmp_path / "repo" / "storage" / "source_demos" / "mug-hang"
    (source / "demos").mkdir(parents=True)
    (source / "source_mesh").mkdir()
    demo = source / "demos" / "episode_0000.mcap"
    demo.write_bytes(b"")
    mesh = source / "source_mesh" / "mesh.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    monkeypatch.chdir(tmp_path)
    recorded = "storage/source_demos/mug-hang/source_mesh/mesh.obj"
    assert recorded_path(demo, recorded) == mesh
    assert recorded_path(demo, str(mesh)) == mesh
    missing = recorded_path(demo, "storage/elsewhere/mesh.obj")
    assert missing == Path("storage/elsewhere/mesh.obj")
    eye = np.eye(4)
    trajectory = SourceTrajectory(demo, "mug-hang", "mug-hang", SegmentBounds(0, 1, 2, 3, 4), np.zeros((4, 4, 4)),
                                  np.zeros(4), eye, eye, eye, np.zeros(3), np.zeros(3), mesh_path=missing)
    with pytest.raises(DemoError, match=r"episode_0000\.mcap: the demonstrated object's mesh .* is not there"):
        trajectory.load_mesh()
    assert len(dataclasses.replace(trajectory, mesh_path=mesh).load_mesh().faces) == 1


def test_table_pose_drops_tilt_and_height():
    tilted = _pose([0.1, 0.2, 0.003], 0.5)
    c, s = np.cos(0.02), np.sin(0.02)
    tilted[:3, :3] = tilted[:3, :3] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    flat = table_pose_matrix(tilted)
    assert np.allclose(flat, _pose([0.1, 0.2, 0.0], 0.5), atol=1e-3)


def test_cross_category_tasks_replay_their_source_categorys_demos():
    assert demo_task_for(TASKS["mug-pour"]) == "teapot-pour"
    assert demo_task_for(TASKS["handbag-hang"]) == "mug-hang"
    assert demo_task_for(TASKS["saw-cut"]) == "knife-cut"
    assert demo_task_for(TASKS["mug-hang"]) == "mug-hang"
    turn = alignment_matrix(TASKS["mug-pour"])
    assert np.allclose(turn[:3, :3] @ [-0.1, 0, 0.05], [0.1, 0, 0.05])  # teapot handle (-x) onto the mug's (+x)
    assert np.allclose(invert(turn) @ turn, np.eye(4))


# ------------------------------------------------------------------------------------------ poses
def test_poses_cover_the_whole_range_and_repeat_with_the_seed():
    region = Region((-0.03, -0.12), TASKS["teapot-pour"].pose_range, -90.0)
    poses = sample_poses(region, 10, seed=3, mesh="teapot_007")
    assert poses == sample_poses(region, 10, seed=3, mesh="teapot_007")
    assert poses != sample_poses(region, 10, seed=4, mesh="teapot_007")
    assert poses != sample_poses(region, 10, seed=3, mesh="teapot_008")  # each mesh its own poses
    assert all(region.contains(p) for p in poses)
    coverage = pose_coverage(region, poses)
    assert min(coverage.values()) > 0.75  # a Latin hypercube spans most of each axis with 10 poses
    yaws = sorted(p.yaw_deg + 90.0 for p in poses)  # one pose in each tenth of [0, 180]
    assert all(18.0 * k <= y < 18.0 * (k + 1) for k, y in enumerate(yaws))
    assert episode_seed(0, "a", 1) == episode_seed(0, "a", 1) != episode_seed(0, "a", 2)


# ------------------------------------------------------------------------------------------ timing
def test_retime_slows_down_uniformly_to_the_limits():
    dt = 0.05
    q = np.linspace(0.0, 1.0, 11)[:, None] * np.ones(7)  # 2 rad/s on every joint
    vel = np.full(7, 1.0)
    out, grip, factor = retime(q, np.where(np.arange(11) < 5, 1.0, -1.0), dt, vel, np.full(7, 1e3), 4.0)
    assert factor == pytest.approx(2.0)
    assert np.abs(np.diff(out, axis=0) / dt).max() <= 1.0 + 1e-9
    assert out[0] == pytest.approx(q[0]) and out[-1] == pytest.approx(q[-1])
    assert (grip == 1.0).sum() == pytest.approx(2 * 5, abs=1)  # the gripper keeps its place along the path
    same, _, one = retime(q * 0.1, np.ones(11), dt, vel, np.full(7, 1e3), 4.0)
    assert one == 1.0 and np.array_equal(same, q * 0.1)
    with pytest.raises(PlanError, match="slowing"):
        retime(q * 10, np.ones(11), dt, vel, np.full(7, 1e3), 4.0)


def test_slerp_poses_interpolate_position_and_orientation():
    a, b = _pose([0, 0, 0.1]), _pose([0.2, 0.0, 0.3], np.pi / 2)
    path = slerp_poses(a, b, 5)
    assert np.allclose(path[0], a) and np.allclose(path[-1], b)
    assert np.allclose(path[2, :3, 3], [0.1, 0.0, 0.2])
    assert np.allclose(path[2, :3, :3], _pose([0, 0, 0], np.pi / 4)[:3, :3])


# ------------------------------------------------------------------------------------------ parquet
def _rows(episode: int, n: int, observed: bool = True) -> EpisodeRows:
    rng = np.random.default_rng(episode)
    obs = None
    if observed:
        obs = {"qpos": rng.normal(size=(n, 9)), "ee_pose": rng.normal(size=(n, 7)), "gripper_width": rng.random((n, 1)),
               "object_pose": rng.normal(size=(n, 7)), "goal_pose": rng.normal(size=(n, 7)),
               "grasped": (rng.random((n, 1)) > 0.5).astype(float), "contact_goal": np.zeros((n, 1)),
               "contact_table": np.ones((n, 1))}
    return EpisodeRows(episode, 100 + episode, (0.1, -0.1, 30.0), "episode_0000.mcap",
                       ["transition_0"] * (n // 2) + ["skill"] * (n - n // 2), rng.normal(size=(n, 7)),
                       np.ones(n), rng.normal(size=(n, 7)), rng.normal(size=(n, 8)), obs, episode == 0,
                       "" if episode == 0 else "task", "" if episode == 0 else "unmet: tilted")


def test_parquet_round_trip_one_row_per_step(tmp_path: Path):
    meta = {"task": "teapot-pour", "mesh": "teapot_003", "episodes": [{"episode": 0}, {"episode": 1}, {"episode": 2}]}
    path = write_trajectories(tmp_path / "t.parquet", "teapot-pour", "teapot_003", 7, [_rows(0, 12), _rows(1, 5)], meta)
    table = read_trajectories(path)
    assert table.num_rows == 17
    df = table.to_pandas()
    assert set(df.episode) == {0, 1} and (df.seed == 7).all() and (df.mesh == "teapot_003").all()
    assert list(df[df.episode == 1].step) == list(range(5))
    assert len(df.qpos.iloc[0]) == 9 and len(df.action.iloc[0]) == 8
    assert df[df.episode == 1].failure_reason.iloc[0] == "task"
    assert read_trajectories(path, successes_only=True).num_rows == 12
    assert [e["episode"] for e in read_episodes(path)] == [0, 1, 2]  # attempts without rows are listed too
    plain = write_trajectories(tmp_path / "p.parquet", "teapot-pour", "m", 0, [_rows(0, 4, observed=False)], meta)
    unobserved = pq.read_table(plain).to_pandas()
    assert np.isnan(np.stack(unobserved.qpos)).all() and unobserved.grasped.isna().all()


def test_reading_something_else_fails_clearly(tmp_path: Path):
    bad = tmp_path / "x.parquet"
    bad.write_bytes(b"nope")
    with pytest.raises(AffordGenError, match=r"x\.parquet"):
        read_episodes(bad)


# ------------------------------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def knife_source(recorded_source) -> Path:
    """The knife-cut task's source (the bundled designated one) and one expert demonstration, in a temporary storage."""
    return recorded_source("knife-cut")


@pytest.mark.sim
@pytest.mark.slow
def test_generate_end_to_end(knife_source: Path, tmp_path: Path):
    from affordgen_ops.sim.assets import fixture_asset
    from affordgen_ops.sim.convex import DecompositionConfig
    from affordgen_ops.trajectories.generate import generate_for_mesh

    knife = fixture_asset("knife", tmp_path / "fixture", DecompositionConfig(resolution=500, mcts_iterations=30))
    out = tmp_path / "knife" / "trajectories.parquet"
    seen = []
    summary = generate_for_mesh("knife-cut", knife_source, knife.mesh_path, knife.keypoints, 2, 0, out,
                                mesh_name="fixture_knife", progress=lambda i, n, o: seen.append((i, n)))
    assert seen == [(0, 2), (1, 2)]
    assert summary.attempts == 2 and summary.successes >= 1, summary.to_json(episodes=True)
    assert summary.successes + sum(summary.failures_by_reason.values()) == 2
    df = pq.read_table(out).to_pandas()
    episodes = read_episodes(out)
    assert [e["episode"] for e in episodes] == [0, 1]
    ran = df.groupby("episode")
    assert set(df.segment) >= {"transition_0", "grasp", "transition_1", "skill"}
    for episode, rows in ran:
        assert list(rows.step) == list(range(len(rows)))
        assert rows.success.nunique() == 1
        assert rows.success.iloc[0] == episodes[episode]["success"]
        pose = episodes[episode]["pose"]
        assert rows.pose_yaw_deg.iloc[0] == pytest.approx(pose["yaw_deg"])
        first = np.asarray(rows.object_pose.iloc[0])
        assert np.allclose(first[:2], [pose["x"], pose["y"]], atol=2e-3)  # the object starts where the pose says
        assert rows.qpos.notna().all() and rows.grasped.any()
    success = df[df.success]
    assert success.contact_goal.any()  # cutting succeeds through contact with the food
    meta = json.loads(pq.read_schema(out).metadata[b"affordgen.generation"])
    assert meta["summary"]["attempts"] == 2 and meta["seed"] == 0


@pytest.mark.sim
@pytest.mark.slow
def test_cli_generate_json(knife_source: Path, tmp_path: Path, capsys):
    from affordgen_cli import main

    storage = knife_source.parent.parent
    mesh = REPO / "data" / "meshes" / "knife" / "knife_001.obj"
    code = main(["generate", "--task", "knife-cut", "--mesh", str(mesh), "--keypoints", "sidecar", "--poses", "1",
                 "--seed", "0", "--storage", str(storage), "--out", str(tmp_path / "out"), "--no-record", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["attempts"] == 1 and 0.0 <= report["yield"] <= 1.0
    assert set(report["failures_by_reason"]) == {"ik", "planning", "task"}
    record = report["meshes"]["knife_001"]
    assert Path(record["out_parquet"]).is_file()
    assert set(record["keypoints"]) >= {"handle_center", "blade_edge_mid"}


def test_cli_refuses_a_missing_mesh(tmp_path: Path, capsys):
    from affordgen_cli import main

    code = main(["generate", "--task", "mug-hang", "--mesh", str(tmp_path / "none.obj"), "--storage", str(tmp_path)])
    assert code == 2
    assert "none.obj: file not found" in capsys.readouterr().err


@pytest.mark.sim
@pytest.mark.slow
def test_cli_a_bad_mesh_costs_only_itself(knife_source: Path, tmp_path: Path, capsys):
    """An unreadable file among good ones: one line naming it, the other mesh still generated, exit 1."""
    from affordgen_cli import main

    storage = knife_source.parent.parent
    bad = tmp_path / "broken knife.obj"
    bad.write_bytes(b"")
    good = REPO / "data" / "meshes" / "knife" / "knife_001.obj"
    code = main(["generate", "--task", "knife-cut", "--mesh", str(bad), "--mesh", str(good), "--keypoints",
                 "sidecar", "--poses", "1", "--seed", "0", "--storage", str(storage), "--out", str(tmp_path / "out"),
                 "--no-record", "--no-sim", "--json"])
    captured = capsys.readouterr()
    assert code == 1
    errors = [line for line in captured.err.splitlines() if line.startswith("affordgen: error:")]
    assert len(errors) == 1 and "broken knife" in errors[0]
    report = json.loads(captured.out)
    (broken,) = [k for k in report["meshes"] if k.startswith("broken_knife")]  # outside the library: + a path hash
    assert "error" in report["meshes"][broken]
    assert report["meshes"]["knife_001"]["attempts"] == 1 and report["attempts"] == 1


def test_grasp_slides_along_a_bar_and_not_on_a_round_patch():
    """A handle's bar (long in z, seen along the approach x) may be slid along; a cube's face may not."""
    import trimesh

    from affordgen_ops.trajectories.plan import grasp_slide_axis

    bar = trimesh.creation.box(extents=(0.01, 0.012, 0.08))
    axis = grasp_slide_axis(bar, np.array([-0.005, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    assert abs(abs(axis[2]) - 1.0) < 1e-3
    cube = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    assert not np.any(grasp_slide_axis(cube, np.array([-0.025, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])))
