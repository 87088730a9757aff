"""Knife cutting: grasp the knife's handle and bring its blade down across the food (paper, appendix).

Success (``success.physical_cut_success``): PhysX reports contact between knife and food, and the blade's
cutting edge -- found on the mesh (``sim.blade``), not the transferred ``blade_edge_mid`` -- lies on the
food's top face across the food, edge down, blade across the food's long axis. The keypoint verdict
recorded beside it (``success.cut_success``): PhysX reports contact between knife and food, the blade edge at
mid-length (the function point) lies on the food's top face, the edge points down and the blade's
plane crosses the food's long axis (blade roughly perpendicular to the food). The knife starts lying
flat in a 20 x 20 cm square, yaw in [0, 90] degrees with its handle toward the robot; the food lies
across in front of it.
"""

from __future__ import annotations

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.blade import blade_edge_of_file
from affordgen_ops.sim.goals import FoodBlock, build_goal
from affordgen_ops.sim.scene import AffordGenEnv, Region
from affordgen_ops.sim.success import CutState, PhysicalCutState, Verdict, cut_success, physical_cut_success

FOOD_POSITION = (0.04, 0.12)
#: The food's yaw: its long axis along world y, so the blade cuts across it held in front of the robot.
FOOD_YAW_DEG = 90.0
#: Canonical directions of a blade lying flat: the edge toward -y, the blade's plane normal along z.
EDGE_DIRECTION = np.array([0.0, -1.0, 0.0])
BLADE_NORMAL = np.array([0.0, 0.0, 1.0])


class CutEnv(AffordGenEnv):
    """Shared by knife-cut and saw-cut."""

    REGION_CENTER = (-0.15, -0.12)
    YAW_OFFSET_DEG = -45.0  # [0, 90] -> world yaw [-45, 45]: the handle (-x) faces the robot
    food = FoodBlock()

    def _build_goal(self) -> None:
        yaw = np.radians(FOOD_YAW_DEG)
        pose = sapien.Pose(p=[*FOOD_POSITION, 0.0], q=[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        self.goal = build_goal(self.scene, self.food, pose, name="food_block")

    def _object_regions(self) -> list[Region]:
        return [Region(self.REGION_CENTER, self.task_spec.pose_range, self.YAW_OFFSET_DEG)]

    def evaluate_state(self) -> Verdict:
        half = np.array([self.food.half_size[0], self.food.half_size[1], self.food.height])  # top above the table
        return cut_success(
            CutState(
                object_pose=self.object_matrix(),
                edge_point=self.object_asset.keypoint(self.task_spec.function_point),
                edge_direction=EDGE_DIRECTION,
                blade_normal=BLADE_NORMAL,
                food_pose=self.goal_matrix(),
                food_half_size=half,
                in_contact=self.contact_state()["goal"],
            )
        )

    def blade_edge(self) -> np.ndarray:
        """The cutting edge's points (canonical) found on this mesh's geometry."""
        path = self.object_asset.mesh_path
        return blade_edge_of_file(str(path), path.stat().st_mtime_ns)

    def physical_verdict(self) -> Verdict:
        half = np.array([self.food.half_size[0], self.food.half_size[1], self.food.height])
        return physical_cut_success(
            PhysicalCutState(
                object_pose=self.object_matrix(),
                edge_points=self.blade_edge(),
                edge_direction=EDGE_DIRECTION,
                blade_normal=BLADE_NORMAL,
                food_pose=self.goal_matrix(),
                food_half_size=half,
                in_contact=self.object_contacts()["goal"],
            )
        )


@register_env(TASKS["knife-cut"].env_id, max_episode_steps=800)
class KnifeCutEnv(CutEnv):
    TASK = "knife-cut"
