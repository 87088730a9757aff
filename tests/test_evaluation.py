"""Closed-loop evaluation: seeds, intervals, policy checks, and rollouts in the real simulator.

Without a trained policy the rollouts use a ``ReplayPolicy``: the expert's recorded knife-cutting source
demonstration, replayed open-loop. On its own mesh at its own start pose it must succeed again by the
physical verdict (and by the mesh's ground-truth keypoints); from a drawn pose with a short step limit it
must end on the limit with its unmet checks recorded. The command line runs two rollouts in two spawned
processes, and a broken mesh among good ones fails its own row only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from affordgen_ops.conventions import EVALUATION_SEED_OFFSET, TASKS, evaluation_seed, is_evaluation_seed
from affordgen_ops.errors import AffordGenError
from affordgen_ops.evaluation import ReplayPolicy, check_policy, wilson_interval
from affordgen_ops.evaluation.policy_protocol import PolicyMismatchError
from affordgen_ops.evaluation.poses import rollout_seed

REPO = Path(__file__).resolve().parent.parent


def test_wilson_interval_matches_the_formula():
    low, high = wilson_interval(5, 10)
    assert (low, high) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_evaluation_seeds_are_disjoint_from_generation_seeds(tmp_path: Path):
    from affordgen_ops.trajectories.generate import generate_for_mesh

    assert evaluation_seed(0) == EVALUATION_SEED_OFFSET and is_evaluation_seed(evaluation_seed(12345))
    assert not is_evaluation_seed(99)
    with pytest.raises(ValueError):
        evaluation_seed(-1)
    with pytest.raises(AffordGenError, match="generation seeds"):
        generate_for_mesh("knife-cut", [tmp_path / "none.mcap"], tmp_path / "m.obj", {}, 1, evaluation_seed(3), None)
    with pytest.raises(AffordGenError, match="generation seed"):
        rollout_seed(7, "knife_001", 0)
    assert rollout_seed(evaluation_seed(7), "knife_001", 0) != rollout_seed(evaluation_seed(7), "knife_001", 1)


def test_a_policy_for_another_task_or_other_shapes_is_refused():
    policy = ReplayPolicy(np.zeros((4, 8)), "knife-cut")
    check_policy(policy, "knife-cut", 1024)
    with pytest.raises(PolicyMismatchError, match="a policy for knife-cut, not saw-cut"):
        check_policy(policy, "saw-cut", 1024)

    class Narrow:
        config = type("C", (), {"task": "knife-cut", "state_dim": 7, "action_dim": 8, "num_points": 1024})()

        def reset(self) -> None: ...

        def act(self, point_cloud, state): ...

    with pytest.raises(PolicyMismatchError, match="state_dim is 7"):
        check_policy(Narrow(), "knife-cut", 1024)
    with pytest.raises(PolicyMismatchError, match="not a policy"):
        check_policy(object(), "knife-cut", 1024)


def test_replay_policy_gives_chunks_and_repeats_the_last_action():
    actions = np.arange(80, dtype=np.float32).reshape(10, 8)
    policy = ReplayPolicy(actions, "knife-cut", n_action_steps=4)
    first = policy.act(np.zeros((1024, 3)), np.zeros(9))
    np.testing.assert_array_equal(first, actions[:4])
    policy.act(None, None)
    np.testing.assert_array_equal(policy.act(None, None), actions[[8, 9, 9, 9]])
    policy.reset()
    np.testing.assert_array_equal(policy.act(None, None), actions[:4])


# ------------------------------------------------------------------------------------------ real simulator
@pytest.fixture(scope="module")
def knife_demo(recorded_source) -> Path:
    return sorted((recorded_source("knife-cut") / "demos").glob("*.mcap"))[0]


@pytest.fixture(scope="module")
def source_mesh() -> Path:
    spec = TASKS["knife-cut"]
    return REPO / "data" / "meshes" / spec.category / f"{spec.source_mesh_key}.obj"


@pytest.mark.sim
@pytest.mark.slow
def test_replayed_source_demo_succeeds_at_its_pose(knife_demo: Path, source_mesh: Path, tmp_path: Path):
    from affordgen_ops.demos import read_demo
    from affordgen_ops.evaluation import EvaluationJob, PolicySource, evaluate_policy
    from affordgen_ops.evaluation.meshes import EvaluationMesh
    from affordgen_ops.sim.scene import TablePose

    policy = ReplayPolicy.from_demo(knife_demo)
    mesh = EvaluationMesh("knife_source", source_mesh, True)
    start = tuple(TablePose.from_matrix(p) for p in policy.source_poses)
    out = tmp_path / "eval"
    job = EvaluationJob(mesh, 0, evaluation_seed(0), out / "knife_source" / "rollouts" / "000.mcap", start)
    summary = evaluate_policy("knife-cut", PolicySource("replay", knife_demo), [mesh], 1, 0, out, jobs=[job],
                              cache_dir=tmp_path / "cache")
    (result,) = summary.results
    assert result.success and result.ended_by == "success" and result.reasons == [], result
    assert result.keypoint_success is True  # the sidecar's ground truth agrees
    assert result.steps <= len(policy.actions)
    assert result.poses[0]["x"] == pytest.approx(start[0].x, abs=1e-4)
    report = summary.to_json()
    assert report["success_rate"] == 1.0 and report["meshes"]["knife_source"]["keypoint_agreement"] == 1.0
    low, high = report["interval_95"]
    assert 0.0 < low < 1.0 and high == 1.0
    table = pq.read_table(out / "knife_source" / "rollouts.parquet").to_pandas()
    assert list(table.success) == [True] and table.ended_by.iloc[0] == "success"
    demo = read_demo(Path(result.mcap))
    assert demo.success and demo.num_steps == result.steps  # no cloud: the replay does not look
    assert demo.extra["evaluation"]["ended_by"] == "success" and demo.extra["evaluation"]["mesh"] == "knife_source"


@pytest.mark.sim
def test_the_observation_is_the_training_path(tmp_path: Path):
    """The rollout's cloud is the episodes stage's crop and sampling of the front camera's view."""
    from affordgen_ops.episodes.assemble import observation_from_camera
    from affordgen_ops.evaluation.observation import joint_state, point_cloud
    from affordgen_ops.sim import camera as cam
    from affordgen_ops.sim import make_env
    from affordgen_ops.sim.assets import fixture_asset
    from affordgen_ops.sim.convex import DecompositionConfig

    env = make_env("knife-cut", fixture_asset("knife", tmp_path, DecompositionConfig(resolution=500,
                                                                                     mcts_iterations=30)))
    try:
        env.reset(seed=1)
        cloud = point_cloud(env)
        xyz, _, ids = cam.render_camera(env.unwrapped, color=False)
        expected = observation_from_camera(xyz, cam.labels_for_ids(ids, env.unwrapped.segment_of_id))
        assert cloud.shape == (cam.NUM_POINTS, 3) and cloud.dtype == np.float32
        np.testing.assert_array_equal(cloud, expected)
        assert np.all(cloud[:, 2] >= cam.DEFAULT_CROP.lower[2])
        state = joint_state(env)
        assert state.shape == (9,) and state.dtype == np.float32
    finally:
        env.close()


def _rollout_cli(argv: list[str]) -> int:
    """``affordgen policy rollout`` through the real entry point (the policy group calls ``register_rollout``)."""
    from affordgen_cli import main

    return main(["policy", "rollout", *argv])


@pytest.mark.sim
@pytest.mark.slow
def test_cli_rollouts_in_two_processes_and_a_broken_mesh_fails_its_row(knife_demo: Path, source_mesh: Path,
                                                                       tmp_path: Path, capsys):
    broken = tmp_path / "broken knife.obj"
    broken.write_bytes(b"")
    code = _rollout_cli(["--task", "knife-cut", "--replay", str(knife_demo), "--mesh", str(source_mesh),
                         "--mesh", str(broken), "--poses", "2", "--seed", "5", "--workers", "2", "--max-steps", "16",
                         "--out", str(tmp_path / "out"), "--json"])
    captured = capsys.readouterr()
    assert code == 1
    errors = [line for line in captured.err.splitlines() if line.startswith("affordgen: error:")]
    assert len(errors) == 1 and "broken knife.obj" in errors[0]
    report = json.loads(captured.out)
    good = report["meshes"][source_mesh.stem]
    assert good["rollouts"] == 2 and good["successes"] == 0 and good["ended_by"] == {"step_limit": 2}
    assert good["reasons"]["contact"] == 2  # 16 steps in, the knife has not reached the food
    (bad,) = [m for name, m in report["meshes"].items() if name.startswith("broken_knife")]
    assert "error" in bad and bad["rollouts"] == 0
    assert report["success_rate"] == 0.0 and report["rollouts"] == 2
    table = pq.read_table(tmp_path / "out" / source_mesh.stem / "rollouts.parquet").to_pandas()
    assert sorted(table.rollout) == [0, 1] and len(set(table.pose_x)) == 2  # two different drawn poses
    assert all(Path(p).is_file() for p in table.mcap)


@pytest.mark.sim
def test_cli_refuses_a_policy_for_another_task_and_a_mesh_of_another_category(knife_demo: Path, tmp_path: Path,
                                                                              capsys):
    mug = REPO / "data" / "meshes" / "mug" / "mug_001.obj"
    code = _rollout_cli(["--task", "saw-cut", "--replay", str(knife_demo), "--mesh", str(mug), "--poses", "1",
                         "--out", str(tmp_path), "--json"])
    captured = capsys.readouterr()
    assert code == 2 and "a policy for knife-cut, not saw-cut" in captured.err
    assert len(captured.err.strip().splitlines()) == 1
    code = _rollout_cli(["--task", "knife-cut", "--replay", str(knife_demo), "--mesh", str(mug), "--poses", "1",
                         "--out", str(tmp_path), "--json"])
    captured = capsys.readouterr()
    assert code == 1 and "a mug, not a knife" in captured.err
    assert json.loads(captured.out)["rollouts"] == 0


@pytest.fixture(scope="module")
def tiny_checkpoints(tmp_path_factory) -> dict[str, Path]:
    """Two real DP3 checkpoints, trained a few steps on synthetic stores: one labelled knife-cut (the
    environment's shapes: 1024 points, 9 states, 8 actions), one for another task with 64 points."""
    from affordgen_ops.policy.config import PolicyConfig
    from affordgen_ops.policy.synthetic import write_synthetic_store
    from affordgen_ops.policy.train import train_policy

    root = tmp_path_factory.mktemp("checkpoints")
    out = {}
    for name, task, points in (("knife", "knife-cut", 1024), ("other", "synthetic-reach", 64)):
        store = write_synthetic_store(root / f"{name}.zarr", n_episodes=2, seed=0, steps=12, num_points=points,
                                      task=task)
        config = PolicyConfig.from_preset("cpu", down_dims=(16, 32, 64), batch_size=4, steps=2, checkpoint_every=2,
                                          device="cpu", task=task)
        train_policy(store, config, root / name)
        out[name] = root / name
    return out


@pytest.mark.sim
@pytest.mark.slow
def test_cli_runs_a_trained_checkpoint_through_the_camera(tiny_checkpoints, source_mesh: Path, tmp_path: Path,
                                                          capsys):
    """A real DP3 checkpoint in closed loop: rendered clouds in, joint targets out (it has learnt nothing)."""
    code = _rollout_cli(["--task", "knife-cut", "--checkpoint", str(tiny_checkpoints["knife"]), "--mesh",
                         str(source_mesh), "--poses", "1", "--max-steps", "12", "--out", str(tmp_path), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    report = json.loads(captured.out)
    rollout = report["meshes"][source_mesh.stem]
    assert rollout["rollouts"] == 1 and set(rollout["ended_by"]) <= {"step_limit", "left_workspace"}
    table = pq.read_table(tmp_path / source_mesh.stem / "rollouts.parquet").to_pandas()
    from affordgen_ops.demos import read_demo

    demo = read_demo(Path(table.mcap.iloc[0]))
    assert demo.points.shape[1:] == (1024, 3) and np.isfinite(demo.points).all()  # what the policy saw


def test_cli_refuses_a_checkpoint_for_another_task(tiny_checkpoints, source_mesh: Path, tmp_path: Path, capsys):
    code = _rollout_cli(["--task", "knife-cut", "--checkpoint", str(tiny_checkpoints["other"]), "--mesh",
                         str(source_mesh), "--poses", "1", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 2 and "a policy for synthetic-reach, not knife-cut" in captured.err
    assert len(captured.err.strip().splitlines()) == 1 and not (tmp_path / source_mesh.stem).exists()
