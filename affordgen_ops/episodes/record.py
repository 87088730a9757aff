"""An episode as a demonstration file: the source demonstrations' MCAP schema (``demos.write_demo``), and
the provenance record that goes beside it.

The MCAP has what a source demonstration has -- Foxglove ``JointStates``, ``PoseInFrame`` (TCP, objects,
goal), ``FrameTransforms``, ``PointCloud`` (x, y, z, colour, segment; here the 1024 assembled points,
coloured by segment) and the JSON action channel -- so ``demos.read_demo`` reads it back and Foxglove
shows it. Joint velocities are not in the trajectories file; they are estimated by central differences
of the recorded positions (``extra.qvel`` says so).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.conventions import TASKS
from affordgen_ops.demos import Demo, DemoAnnotations, SkillSegment, write_demo
from affordgen_ops.episodes.trajectory import TrajectoryEpisode
from affordgen_ops.sim.camera import FRONT_CAMERA, SEGMENT_COLORS

#: Bumped when the episodes an unchanged input gives would change (the asset's code version).
EPISODES_VERSION = "2"
RECORD_SCHEMA = "affordgen.episodes/1"


def _grasp_steps(command: np.ndarray, count: int, spans: list[tuple[int, int]]) -> list[int]:
    """The step before each closing of the gripper command (+1 -> -1), one per skill segment."""
    closes = [int(t) for t in np.flatnonzero((command[:-1] > 0) & (command[1:] <= 0))]
    out = []
    for k in range(count):
        start = spans[k][0]
        before = [t for t in closes if t < start]
        out.append(before[-1] if before else max(start - 1, 0))
    return out


def episode_demo(episode: TrajectoryEpisode, points: np.ndarray, segments: np.ndarray, control_freq: float,
                 joint_names: list[str], mesh: dict[str, Any], keypoints: dict[str, list[float]],
                 extra: dict[str, Any]) -> Demo:
    """The episode's ``Demo``: its recorded states and actions, and the assembled clouds (T, N, 3)."""
    spec = TASKS[episode.task]
    spans = episode.skill_spans()
    grasps = _grasp_steps(episode.action[:, -1], len(spans), spans)
    annotations = None
    if spans and spec.affording_point in keypoints and spec.function_point in keypoints:
        annotations = DemoAnnotations(
            [SkillSegment(k, g, s, e) for k, (g, (s, e)) in enumerate(zip(grasps, spans, strict=True))],
            spec.affording_point, spec.function_point,
            np.asarray(keypoints[spec.affording_point], float), np.asarray(keypoints[spec.function_point], float))
    qvel = np.gradient(episode.qpos, axis=0) * control_freq if episode.num_steps > 1 else np.zeros_like(episode.qpos)
    return Demo(
        task=episode.task, control_freq=float(control_freq), joint_names=list(joint_names),
        qpos=episode.qpos, qvel=qvel, ee_pose=episode.ee_pose, gripper_width=episode.gripper_width,
        gripper_command=episode.action[:, -1].copy(), action=episode.action, object_pose=episode.object_pose,
        goal_pose=episode.goal_pose, points=np.asarray(points, np.float32),
        point_rgb=SEGMENT_COLORS[np.asarray(segments, np.int64)].astype(np.uint8),
        point_segment=np.asarray(segments, np.uint8), annotations=annotations, mesh=mesh,
        success=bool(episode.success), seed=int(episode.episode_seed),
        extra={"point_colors": "segment", "camera": vars(FRONT_CAMERA), "qvel": "central differences of qpos",
               **extra},
    )


def write_episode(path: Path, demo: Demo) -> Path:
    """Write the episode's MCAP (atomically)."""
    return write_demo(demo, Path(path))
