"""Shoe organizing, the task of two objects, generated end to end in the real simulator.

The shoe-organize expert records one source demonstration on the bundled source shoe: two
grasp-and-skill segments, the nearer shoe then the farther, each picked at its heel and set on its place
on the rack's shelf. Generation replays each shoe's segments on that shoe at a newly drawn pair of poses
and runs the trajectory in ``ShoeOrganizeEnv`` (other shoes: ``benchmarks/generation_yield.py``). The
test checks the split into per-object segments, the poses (both shoes inside their regions, apart, the
same for the same seed), the parquet's rows and per-object columns, and the outcome. About a minute on
the 2-core machine (load average 2-3), most of it recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from affordgen_ops.conventions import TASKS


@pytest.fixture(scope="module")
def shoe_source(recorded_source) -> Path:
    """The shoe-organize task's source (the bundled one) and one expert demonstration, in a temporary storage."""
    return recorded_source("shoe-organize")


@pytest.mark.sim
@pytest.mark.slow
def test_shoe_organize_generates_both_shoes(shoe_source: Path, tmp_path: Path) -> None:
    from affordgen_ops.task_source import read_task_source
    from affordgen_ops.trajectories.generate import NOT_GENERATED, demos_of, generate_for_mesh
    from affordgen_ops.trajectories.store import read_episodes

    assert "shoe-organize" not in NOT_GENERATED
    # the bundled source shoe itself, at newly drawn poses: its convex decomposition is already made by the
    # recording (a new mesh's takes half a minute more); other meshes are the benchmark's
    source = read_task_source(shoe_source)
    points = source.keypoints_for_target()
    out = tmp_path / "shoe" / "trajectories.parquet"
    summary = generate_for_mesh("shoe-organize", demos_of(shoe_source), source.canonical.mesh_path, points, 1, 0,
                                out, mesh_name=source.canonical.key)
    report = summary.to_json(episodes=True)
    assert summary.attempts == 1 and summary.successes + sum(summary.failures_by_reason.values()) == 1, report
    assert summary.successes == 1, report  # deterministic: the same seed, the same run

    episode = read_episodes(out)[0]
    poses = episode["object_poses"]
    assert len(poses) == 2 and episode["pose"] == poses[0]
    df = pq.read_table(out).to_pandas()
    assert list(df.step) == list(range(len(df))) and (df.episode == 0).all()
    assert (df.success == episode["success"]).all() and (df.task == "shoe-organize").all()
    # each shoe: transition, grasp, transition, skill, in order, and the object each step handles
    order = list(dict.fromkeys(df.segment))
    assert order == ["transition_0", "grasp_0", "transition_1", "skill_0",
                     "transition_2", "grasp_1", "transition_3", "skill_1"]
    for name, group in df.groupby("segment", observed=True):
        assert group.object_index.nunique() == 1
        assert group.object_index.iloc[0] == (0 if name in order[:4] else 1)
    # the shoes start where the poses say, apart, and each is grasped during its own segments only
    first = df.iloc[0]
    assert np.allclose(np.asarray(first.object_pose)[:2], [poses[0]["x"], poses[0]["y"]], atol=3e-3)
    assert np.allclose(np.asarray(first.object_1_pose)[:2], [poses[1]["x"], poses[1]["y"]], atol=3e-3)
    assert first.object_1_pose_x == pytest.approx(poses[1]["x"]) and first.pose_x == pytest.approx(poses[0]["x"])
    assert np.linalg.norm(np.asarray(first.object_pose)[:2] - np.asarray(first.object_1_pose)[:2]) > 0.1
    assert df[df.object_index == 0].grasped.any() and df[df.object_index == 1].object_1_grasped.any()
    assert not df[df.object_index == 0].object_1_grasped.any()
    # both end on the shelf: on the goal, off the table
    last = df.iloc[-1]
    assert last.contact_goal and last.object_1_contact_goal and not last.contact_table
    assert df.qpos.notna().all() and len(df.object_1_pose.iloc[0]) == 7


def test_object_poses_are_apart_in_range_and_seeded() -> None:
    """Both shoes' poses cover their own regions, are redrawn where they overlap, and repeat with the seed."""
    from affordgen_ops.sim.scene import Region
    from affordgen_ops.trajectories.poses import sample_object_poses, sample_poses

    spec = TASKS["shoe-organize"]
    regions = [Region((-0.2, -0.16), spec.pose_range, -60.0), Region((0.0, -0.3), spec.pose_range, -60.0)]

    def apart(poses) -> bool:
        return float(np.hypot(poses[0].x - poses[1].x, poses[0].y - poses[1].y)) > 0.2

    episodes = sample_object_poses(regions, 10, 3, "shoe_x", apart)
    assert episodes == sample_object_poses(regions, 10, 3, "shoe_x", apart)
    assert [e[0] for e in episodes] == sample_poses(regions[0], 10, 3, "shoe_x")  # object 0 as for one object
    for poses in episodes:
        assert apart(poses) and all(r.contains(p) for r, p in zip(regions, poses, strict=True))
