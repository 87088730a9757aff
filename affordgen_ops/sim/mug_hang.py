"""Mug hanging: grasp the mug by its handle and thread the handle onto the rack's prong (paper, appendix).

Success (``success.physical_hang_success``, by physics alone): after release the mug hangs supported by the
rack alone -- touching the rack, not the table nor the robot, its lowest point off the table and above
the rack's base plate, at rest. The
keypoint verdict recorded beside it (``success.hang_success``): the prong crosses the plane of the handle's
loop inside the loop (the hole, the task's function point), and after release the mug hangs there -- not grasped, not
touching the table, touching the rack, at rest. The mug starts in a 10 x 15 cm box, yaw in [0, 180]
degrees with its handle on the robot's side; the rack's prong points back toward the robot.
"""

from __future__ import annotations

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.goals import MugRack, build_goal
from affordgen_ops.sim.scene import AffordGenEnv, Region
from affordgen_ops.sim.success import (
    HangState,
    PhysicalHangState,
    Verdict,
    apply,
    hang_success,
    hole_radius_from_keypoints,
    physical_hang_success,
)

#: The rack's post position and yaw: its prong points toward -x (the robot), tip at about x = 0.
RACK_POSITION = (0.09, 0.15)
RACK_YAW_DEG = 180.0
#: Height of the top of the rack's base plate above the rack's origin (``goals.MugRack.add_shapes``: a box
#: 12 mm thick on the floor): a mug that falls onto the plate is not hanging (``PhysicalHangState.floor_z``).
RACK_BASE_TOP_M = 0.012
#: Normal of the handle loop's plane in the canonical frame: mug and handbag loops lie in the x-z plane.
LOOP_AXIS = np.array([0.0, 1.0, 0.0])


class HangEnv(AffordGenEnv):
    """Shared by mug-hang and handbag-hang."""

    ANGULAR_DAMPING = 2.0  # a released mug stops swinging within seconds (stack notes)
    REGION_CENTER = (-0.12, -0.12)
    YAW_OFFSET_DEG = 90.0
    rack = MugRack()

    def _build_goal(self) -> None:
        q = [np.cos(np.radians(RACK_YAW_DEG) / 2), 0.0, 0.0, np.sin(np.radians(RACK_YAW_DEG) / 2)]
        self.goal = build_goal(self.scene, self.rack, sapien.Pose(p=[*RACK_POSITION, 0.0], q=q), name="mug_rack")

    def _object_regions(self) -> list[Region]:
        return [Region(self.REGION_CENTER, self.task_spec.pose_range, self.YAW_OFFSET_DEG)]

    def prong_world(self) -> tuple[np.ndarray, np.ndarray]:
        """(base, tip) of the prong in the world."""
        goal = self.goal_matrix()
        return apply(goal, self.rack.prong_base), apply(goal, self.rack.keypoints()["prong_tip"])

    def hole_radius(self) -> float:
        return hole_radius_from_keypoints(
            self.object_asset.keypoint(self.task_spec.function_point),
            self.object_asset.keypoint(self.task_spec.affording_point),
        )

    def evaluate_state(self) -> Verdict:
        base, tip = self.prong_world()
        lin, ang = self.speeds()
        contacts = self.contact_state()  # one pass over the scene's contacts
        return hang_success(
            HangState(
                object_pose=self.object_matrix(),
                hole_point=self.object_asset.keypoint(self.task_spec.function_point),
                hole_axis=LOOP_AXIS,
                hole_radius=self.hole_radius(),
                prong_base=base,
                prong_tip=tip,
                grasped=contacts["grasped"],
                touching_table=contacts["table"],
                touching_rack=contacts["goal"],
                linear_speed=lin,
                angular_speed=ang,
            )
        )

    def physical_verdict(self) -> Verdict:
        lin, ang = self.speeds()
        contacts = self.object_contacts()
        return physical_hang_success(
            PhysicalHangState(
                grasped=self.contact_state()["grasped"],
                touching_table=contacts["table"],
                touching_rack=contacts["goal"],
                touching_robot=contacts["robot"],
                lowest_z=self.lowest_z(),
                linear_speed=lin,
                angular_speed=ang,
                floor_z=float(self.goal_matrix()[2, 3]) + RACK_BASE_TOP_M,
            )
        )


@register_env(TASKS["mug-hang"].env_id, max_episode_steps=800)
class MugHangEnv(HangEnv):
    TASK = "mug-hang"
