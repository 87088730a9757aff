"""Demonstrations: grasp-time detection, MCAP round trip, annotation checks, user imports.

The fast tests build demonstrations from arrays; ``test_expert_demo_round_trip`` records a real
expert episode in the simulator (software Vulkan) and reads it back.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from affordgen_ops.conventions import TASKS
from affordgen_ops.demos import (
    Demo,
    DemoError,
    SkillSegment,
    apply_user_annotations,
    detect_grasp_step,
    detect_grasps,
    import_demo,
    read_demo,
    write_demo,
)
from affordgen_ops.errors import AffordGenError

MUG_KEYPOINTS = {"handle_grip": [0.06, 0.0, 0.04], "handle_hole": [0.03, 0.0, 0.04], "pour_lip": [-0.05, 0.0, 0.08]}


def width_profile(n: int = 60, close_at: int = 20, release_at: int | None = 45, held: float = 0.013) -> np.ndarray:
    # noise well under the onset tolerance (2e-4 m), as in the simulator
    """Open (8 cm), closing over 4 steps from ``close_at`` onto something ``held`` wide, opening at ``release_at``."""
    w = np.full(n, 0.08)
    for k in range(4):
        w[close_at + 1 + k] = 0.08 - (0.08 - held) * (k + 1) / 4
    w[close_at + 5 :] = held
    if release_at is not None:
        w[release_at:] = np.linspace(held, 0.08, 5).tolist() + [0.08] * (n - release_at - 5)
    return w + np.random.RandomState(0).normal(0, 2e-5, n)


def synthetic_demo(n: int = 60, points: int = 32, task: str = "mug-hang", width: np.ndarray | None = None) -> Demo:
    rng = np.random.RandomState(1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    width = width_profile(n, release_at=45 if n >= 55 else None) if width is None else width
    k = 2 if task == "shoe-organize" else 1
    return Demo(
        task=task,
        control_freq=20.0,
        joint_names=[f"panda_joint{i}" for i in range(1, 8)] + ["f1", "f2"],
        qpos=rng.normal(size=(n, 9)),
        qvel=rng.normal(size=(n, 9)),
        ee_pose=np.hstack([rng.normal(size=(n, 3)), quat]),
        gripper_width=width,
        gripper_command=np.where(np.arange(n) > 20, -1.0, 1.0),
        action=rng.normal(size=(n, 8)),
        object_pose=np.stack([np.hstack([rng.normal(size=(n, 3)), quat])] * k, axis=1),
        goal_pose=np.hstack([rng.normal(size=(n, 3)), quat]),
        points=rng.normal(size=(n, points, 3)).astype(np.float32),
        point_rgb=rng.randint(0, 255, size=(n, points, 3)).astype(np.uint8),
        point_segment=rng.randint(0, 4, size=(n, points)).astype(np.uint8),
        mesh={"name": "mug_000", "category": "mug", "keypoints": MUG_KEYPOINTS},
        success=True,
        seed=7,
    )


# ------------------------------------------------------------------------------------------ grasp time
def test_grasp_step_is_the_onset_of_closing():
    assert detect_grasp_step(width_profile(close_at=20)) == 20
    assert detect_grasps(width_profile(close_at=20, release_at=45)) == [(20, 46)]


def test_closing_on_nothing_is_not_a_grasp():
    assert detect_grasps(width_profile(held=0.0)) == []
    with pytest.raises(AffordGenError, match="never closes"):
        detect_grasp_step(np.full(30, 0.08))


def test_two_grasps_are_found_in_order():
    w = np.concatenate([width_profile(50, 10, 30), width_profile(50, 15, 40, held=0.02)])
    assert [g for g, _ in detect_grasps(w)] == [10, 65]


# ------------------------------------------------------------------------------------------ MCAP
def test_mcap_round_trip_keeps_every_field(tmp_path: Path):
    demo = synthetic_demo()
    apply_user_annotations(demo, write_annotations(tmp_path, skill_segments=[[30, 44]]))
    path = write_demo(demo, tmp_path / "demo.mcap")
    back = read_demo(path)
    for name in ("qpos", "qvel", "ee_pose", "gripper_width", "gripper_command", "action", "object_pose", "goal_pose"):
        np.testing.assert_allclose(getattr(back, name), getattr(demo, name), atol=1e-9, err_msg=name)
    np.testing.assert_allclose(back.points, demo.points, atol=0)
    np.testing.assert_array_equal(back.point_rgb, demo.point_rgb)
    np.testing.assert_array_equal(back.point_segment, demo.point_segment)
    assert back.annotations.segments == [SkillSegment(0, 20, 30, 44)]
    assert back.annotations.function_point_name == "handle_hole"
    np.testing.assert_allclose(back.annotations.affording_point, MUG_KEYPOINTS["handle_grip"])
    assert (back.task, back.seed, back.success, back.joint_names) == (demo.task, 7, True, demo.joint_names)


def test_mcap_opens_with_foxglove_schemas(tmp_path: Path):
    from mcap.reader import make_reader

    path = write_demo(synthetic_demo(n=30), tmp_path / "demo.mcap")
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    schemas = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert {
        "foxglove.JointStates",
        "foxglove.PoseInFrame",
        "foxglove.FrameTransforms",
        "foxglove.PointCloud",
    } <= schemas


def test_reading_something_else_fails_clearly(tmp_path: Path):
    bad = tmp_path / "notes.mcap"
    bad.write_bytes(b"hello")
    with pytest.raises(DemoError, match=r"notes\.mcap"):
        read_demo(bad)
    with pytest.raises(DemoError, match="does not exist"):
        read_demo(tmp_path / "missing.mcap")


# ------------------------------------------------------------------------------------------ annotations
def write_annotations(tmp_path: Path, **fields) -> Path:
    data = {
        "task": "mug-hang",
        "skill_segments": [[30, 44]],
        "affording_point": "handle_grip",
        "function_point": "handle_hole",
    }
    data.update(fields)
    path = tmp_path / "annotations.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"task": "mug-pour"}, "annotations are for mug-pour"),
        ({"task": "tea"}, "'task' must be one of"),
        ({"skill_segments": [[10, 44]]}, "not after the grasp"),
        ({"skill_segments": [[30, 90]]}, "runs past"),
        ({"skill_segments": [[30, 25]]}, "is empty"),
        ({"skill_segments": "30-44"}, "must be a list"),
        ({"skill_segments": [[30, 44], [46, 50]]}, "closes on an object 1 time"),
        ({"grasp_steps": [35]}, "gripper closes at step 20"),
        ({"affording_point": "spout_tip"}, "not among the mesh's"),
        ({"function_point": [0.5, 0.0, 0.04]}, "m from the mesh's keypoint"),
        ({"function_point": [0.0, "x", 1.0]}, "three finite numbers"),
    ],
)
def test_bad_annotations_are_refused_with_the_reason(tmp_path: Path, fields, message):
    with pytest.raises(DemoError, match=message) as info:
        apply_user_annotations(synthetic_demo(), write_annotations(tmp_path, **fields))
    assert "annotations.json" in str(info.value)


def test_unreadable_annotation_file(tmp_path: Path):
    path = tmp_path / "annotations.json"
    path.write_text("{not json")
    with pytest.raises(DemoError, match="unreadable annotation JSON"):
        apply_user_annotations(synthetic_demo(), path)


def test_import_user_mcap_detects_the_grasp(tmp_path: Path):
    raw = synthetic_demo(width=width_profile(close_at=12, release_at=None))
    src = write_demo(raw, tmp_path / "mine.mcap")
    out = tmp_path / "imported.mcap"
    import_demo(src, write_annotations(tmp_path, skill_segments=[[25, 55]], grasp_steps=[13]), out)
    demo = read_demo(out)
    assert demo.annotations.grasp_step == 12
    assert demo.annotations.skill_start == 25


def test_import_refuses_unknown_formats(tmp_path: Path):
    path = tmp_path / "demo.csv"
    path.write_text("t,x\n")
    with pytest.raises(DemoError, match=r"must be an \.mcap"):
        import_demo(path, write_annotations(tmp_path), tmp_path / "out.mcap")


def test_tasks_know_their_points():
    for spec in TASKS.values():
        assert spec.affording_point and spec.function_point


# ------------------------------------------------------------------------------------------ command line
def test_cli_import_and_show(tmp_path: Path, capsys):
    from affordgen_cli import main

    src = write_demo(synthetic_demo(), tmp_path / "mine.mcap")
    notes = write_annotations(tmp_path, skill_segments=[[30, 44]])
    out = tmp_path / "imported.mcap"
    assert main(["demo", "import", str(src), "--annotations", str(notes), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["annotations"]["segments"][0]["grasp_step"] == 20
    assert main(["demo", "show", str(out), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["num_steps"] == 60 and shown["task"] == "mug-hang" and shown["points_per_frame"] == 32


def test_cli_reports_bad_annotations_in_one_line(tmp_path: Path, capsys):
    from affordgen_cli import main

    src = write_demo(synthetic_demo(), tmp_path / "mine.mcap")
    notes = write_annotations(tmp_path, skill_segments=[[5, 44]])
    assert main(["demo", "import", str(src), "--annotations", str(notes), "--out", str(tmp_path / "o.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "annotations.json" in err and "not after the grasp" in err
    assert not (tmp_path / "o.mcap").exists()


# ------------------------------------------------------------------------------------------ recorded by the expert
@pytest.mark.sim
def test_expert_demo_round_trip(tmp_path: Path):
    """One real knife-cut episode by the expert, recorded with point clouds, read back through ``read_demo``."""
    from affordgen_ops.demos import detect_grasps
    from affordgen_ops.experts import record_source_demos
    from affordgen_ops.sim import camera as cam
    from affordgen_ops.sim.assets import generated_asset

    knife = generated_asset("knife", 0, tmp_path / "meshes")
    small = cam.CameraSpec(width=160, height=120)  # a quarter of the pixels: the test renders every step
    summary = record_source_demos(
        "knife-cut", knife.mesh_path, knife.keypoints, episodes=1, seed=0, out_dir=tmp_path / "demos", camera=small
    )
    assert summary["success_rate"] == 1.0, summary
    assert summary["source_demo"] == str(tmp_path / "demos" / "episode_0000.mcap")
    assert json.loads((tmp_path / "demos" / "summary.json").read_text())["episodes"][0]["success"]

    demo = read_demo(summary["source_demo"])
    n = demo.num_steps
    assert demo.task == "knife-cut" and demo.success and n == summary["episodes"][0]["steps"]
    assert demo.qpos.shape == (n, 9) and demo.action.shape == (n, 8) and demo.object_pose.shape == (n, 1, 7)
    assert demo.points.shape == (n, cam.NUM_POINTS, 3)
    assert {cam.SEGMENT_ROBOT, cam.SEGMENT_OBJECT, cam.SEGMENT_GOAL} <= set(np.unique(demo.point_segment[0]).tolist())
    ann = demo.annotations
    assert ann.grasp_step == detect_grasps(demo.gripper_width)[0][0]
    first_close = int(np.argmax(demo.gripper_command < 0))  # the expert's command, which detection never reads
    assert abs(ann.grasp_step - first_close) <= 1
    assert ann.grasp_step < ann.skill_start < ann.skill_end <= n
    np.testing.assert_allclose(ann.affording_point, knife.keypoint("handle_center"))
    np.testing.assert_allclose(ann.function_point, knife.keypoint("blade_edge_mid"))
    # the object moves with the hand after the grasp and lies still before it
    assert np.ptp(demo.object_pose[: ann.grasp_step, 0, :3], axis=0).max() < 0.005
    assert np.linalg.norm(demo.object_pose[-1, 0, :3] - demo.object_pose[0, 0, :3]) > 0.1

    # the same episode as a ManiSkill trajectory file (what RecordEpisode writes), imported as a user's demo
    import h5py

    from affordgen_ops.demos import demo_from_maniskill_h5

    n = ann.skill_end
    h5 = tmp_path / "user_traj.h5"
    with h5py.File(h5, "w") as fh:
        traj = fh.create_group("traj_0")
        root = np.tile([-0.615, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0] + [0.0] * 6, (n, 1))
        traj["env_states/articulations/panda"] = np.hstack([root, demo.qpos[:n], demo.qvel[:n]]).astype(np.float32)
        traj["env_states/actors/object_0"] = np.hstack([demo.object_pose[:n, 0], np.zeros((n, 6))]).astype(np.float32)
        traj["actions"] = demo.action[:n].astype(np.float32)
    replayed = demo_from_maniskill_h5(h5, "knife-cut", knife, point_cloud=False)
    np.testing.assert_allclose(replayed.gripper_width, demo.gripper_width[:n], atol=1e-5)
    notes = tmp_path / "user_annotations.json"
    notes.write_text(json.dumps({"task": "knife-cut", "skill_segments": [[ann.skill_start, n]],
                                 "affording_point": "handle_center", "function_point": "blade_edge_mid"}))
    imported = apply_user_annotations(replayed, notes, {k: v.tolist() for k, v in knife.keypoints.items()})
    assert imported.annotations.grasp_step == ann.grasp_step
    with pytest.raises(DemoError, match=re.escape("user_traj.h5: no 'traj_3' trajectory")):
        demo_from_maniskill_h5(h5, "knife-cut", knife, episode=3)
