"""A recorded demonstration as a trajectories file: the source demonstration's own trajectory.

Rendering it gives the synthesised cloud of a trajectory whose environment-camera cloud is known (the
source records it), which measures the gap between training inputs (synthesised) and evaluation inputs
(the environment's camera): ``benchmarks/episode_throughput.py`` and ``tests/test_episodes_render.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from affordgen_ops.demos import Demo
from affordgen_ops.trajectories.store import EpisodeRows, write_trajectories


def segment_names(demo: Demo) -> list[str]:
    """Per step: ``skill`` (``skill_<i>`` with several objects) inside an annotated skill segment, ``grasp``
    from a grasp step to its skill, ``transition_0`` elsewhere."""
    names = ["transition_0"] * demo.num_steps
    segments = demo.annotations.segments if demo.annotations else []
    several = demo.num_objects > 1
    for seg in segments:
        suffix = f"_{seg.object_index}" if several else ""
        for t in range(seg.grasp_step, seg.skill_start):
            names[t] = "grasp" + suffix
        for t in range(seg.skill_start, min(seg.skill_end, demo.num_steps)):
            names[t] = "skill" + suffix
    return names


def write_demo_trajectory(demo: Demo, demo_name: str, mesh_key: str, mesh_file: Path | str, path: Path | str,
                          keypoints: dict[str, list[float]] | None = None, episodes: int = 1) -> Path:
    """Write ``demo``'s recorded states as a trajectories parquet (``trajectories.store``): ``episodes``
    copies of it, numbered 0.. with episode seeds ``seed + i`` (so their goal-frame draws differ)."""
    k = demo.num_objects
    n = demo.num_steps
    observed = {"qpos": demo.qpos, "ee_pose": demo.ee_pose, "gripper_width": demo.gripper_width,
                "object_pose": demo.object_pose[:, 0], "goal_pose": demo.goal_pose,
                "grasped": np.zeros(n, bool), "contact_goal": np.zeros(n, bool), "contact_table": np.zeros(n, bool)}
    for j in range(1, k):
        observed.update({f"object_{j}_pose": demo.object_pose[:, j], f"object_{j}_grasped": np.zeros(n, bool),
                         f"object_{j}_contact_goal": np.zeros(n, bool),
                         f"object_{j}_contact_table": np.zeros(n, bool)})
    poses = []
    for j in range(k):
        m = demo.object_matrix(0, j)
        poses.append((float(m[0, 3]), float(m[1, 3]), float(np.degrees(np.arctan2(m[1, 0], m[0, 0])))))
    rows = [EpisodeRows(
        episode=i, episode_seed=int(demo.seed or 0) + i, pose=poses[0], source_demo=demo_name,
        segment=segment_names(demo), planned_qpos=demo.action[:, :7], planned_gripper=demo.action[:, -1],
        planned_ee_pose=demo.ee_pose, action=demo.action, observed=observed, success=bool(demo.success),
        failure_reason="", failure_detail="",
        object_index=None if k == 1 else np.zeros(n, np.int8), other_poses=poses[1:]) for i in range(episodes)]
    metadata = {"task": demo.task, "mesh": mesh_key, "seed": int(demo.seed or 0), "mesh_file": str(mesh_file),
                "keypoints": keypoints or {},
                "episodes": [{"episode": i, "success": bool(demo.success)} for i in range(episodes)],
                "note": "a recorded demonstration's own trajectory"}
    return write_trajectories(Path(path), demo.task, mesh_key, int(demo.seed or 0), rows, metadata, k)
