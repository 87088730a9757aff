"""What a demonstration is once read: arrays over its control steps, its annotations, and the one error type
for a demonstration or annotation file that cannot be used.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.errors import AffordGenError


class DemoError(AffordGenError):
    """A demonstration or its annotation file cannot be used; the message names the file and why."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path.name}: {problem}")


@dataclass(frozen=True)
class SkillSegment:
    """One grasp-and-skill of an object: the grasp time and the skill segment, half-open [start, end)."""

    object_index: int
    grasp_step: int
    skill_start: int
    skill_end: int


@dataclass
class DemoAnnotations:
    """What the paper extracts from a source demonstration."""

    segments: list[SkillSegment]
    affording_point_name: str
    function_point_name: str
    affording_point: np.ndarray  #: object canonical frame
    function_point: np.ndarray  #: object canonical frame

    @property
    def grasp_step(self) -> int:
        return self.segments[0].grasp_step

    @property
    def skill_start(self) -> int:
        return self.segments[0].skill_start

    @property
    def skill_end(self) -> int:
        return self.segments[0].skill_end

    def to_json(self) -> dict[str, Any]:
        return {
            "segments": [vars(s) for s in self.segments],
            "affording_point": {"name": self.affording_point_name, "xyz": np.asarray(self.affording_point).tolist()},
            "function_point": {"name": self.function_point_name, "xyz": np.asarray(self.function_point).tolist()},
        }

    @staticmethod
    def from_json(data: dict[str, Any]) -> DemoAnnotations:
        return DemoAnnotations(
            segments=[SkillSegment(**s) for s in data["segments"]],
            affording_point_name=data["affording_point"]["name"],
            function_point_name=data["function_point"]["name"],
            affording_point=np.asarray(data["affording_point"]["xyz"], dtype=float),
            function_point=np.asarray(data["function_point"]["xyz"], dtype=float),
        )


@dataclass
class Demo:
    """One demonstration, as arrays over its T control steps (poses are p + wxyz, world frame)."""

    task: str
    control_freq: float
    joint_names: list[str]
    qpos: np.ndarray  #: (T, 9)
    qvel: np.ndarray  #: (T, 9)
    ee_pose: np.ndarray  #: (T, 7)
    gripper_width: np.ndarray  #: (T,) metres between the fingers
    gripper_command: np.ndarray  #: (T,) +1 open, -1 closed (the action's last entry)
    action: np.ndarray  #: (T, 8) joint targets and gripper command
    object_pose: np.ndarray  #: (T, K, 7), K objects
    goal_pose: np.ndarray  #: (T, 7)
    points: np.ndarray  #: (T, N, 3) float32
    point_rgb: np.ndarray  #: (T, N, 3) uint8: camera colour, or the segment's display colour (extra["point_colors"])
    point_segment: np.ndarray  #: (T, N) uint8 (camera.SEGMENT_*)
    annotations: DemoAnnotations | None = None
    mesh: dict[str, Any] = field(default_factory=dict)  #: path, name, identity, keypoints (canonical)
    success: bool | None = None
    seed: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return len(self.qpos)

    @property
    def num_objects(self) -> int:
        return self.object_pose.shape[1]

    def object_matrix(self, step: int, i: int = 0) -> np.ndarray:
        from affordgen_ops.sim.scene import pose_matrix

        return pose_matrix(self.object_pose[step, i, :3], self.object_pose[step, i, 3:])

    def ee_matrix(self, step: int) -> np.ndarray:
        from affordgen_ops.sim.scene import pose_matrix

        return pose_matrix(self.ee_pose[step, :3], self.ee_pose[step, 3:])


def stack_points(rows: list[np.ndarray], key: str) -> np.ndarray:
    """Stack per-step point arrays; a frame with fewer points (a sparse view) is padded by repeating its last."""
    if not rows:
        shape = {"points": (0, 0, 3), "point_rgb": (0, 0, 3), "point_segment": (0, 0)}[key]
        return np.zeros(shape, dtype=np.float32 if key == "points" else np.uint8)
    n = max(len(r) for r in rows)
    padded = [r if len(r) == n else np.concatenate([r, np.repeat(r[-1:], n - len(r), axis=0)]) for r in rows]
    return np.stack(padded)
