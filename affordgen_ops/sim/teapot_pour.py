"""Teapot pouring: grasp the teapot's handle, bring the spout over the cup and tilt it (paper, appendix).

Success (``success.pour_success``): the spout tip (the task's function point) lies above the cup's
opening, no more than 15 cm over the rim, the teapot tilted toward its spout by at least 30 degrees,
and still held. The teapot starts in a 20 x 20 cm square, yaw in [0, 180] degrees (handle facing the
robot's side at every yaw); the cup stands fixed to the robot's left.
"""

from __future__ import annotations

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.goals import Cup, build_goal
from affordgen_ops.sim.scene import AffordGenEnv, Region
from affordgen_ops.sim.success import PourState, Verdict, apply, pour_direction, pour_success

CUP_POSITION = (0.06, 0.17)


class PourEnv(AffordGenEnv):
    """Shared by teapot-pour and mug-pour: the function point must end over the cup, tilted toward it."""

    REGION_CENTER = (-0.03, -0.12)
    YAW_OFFSET_DEG = -90.0
    cup = Cup()

    def _build_goal(self) -> None:
        self.goal = build_goal(self.scene, self.cup, sapien.Pose(p=[*CUP_POSITION, 0.0]), name="cup")

    def _object_regions(self) -> list[Region]:
        return [Region(self.REGION_CENTER, self.task_spec.pose_range, self.YAW_OFFSET_DEG)]

    def rim_center(self) -> np.ndarray:
        return apply(self.goal_matrix(), self.cup.keypoints()["rim_center"])

    def evaluate_state(self) -> Verdict:
        point = self.object_asset.keypoint(self.task_spec.function_point)
        return pour_success(
            PourState(
                object_pose=self.object_matrix(),
                function_point=point,
                pour_direction=pour_direction(point),
                rim_center=self.rim_center(),
                rim_radius=self.cup.rim_radius,
                held=self.is_grasping(),
            )
        )


@register_env(TASKS["teapot-pour"].env_id, max_episode_steps=800)
class TeapotPourEnv(PourEnv):
    TASK = "teapot-pour"
