"""Shoe organizing: grasp each shoe at its heel and place both on the rack's shelf, aligned (paper, appendix).

Two copies of the shoe mesh start on the table, the nearer and the farther, each in a 15 x 25 cm box,
yaw in [0, 120] degrees (heels toward the robot), never overlapping. Success
(``success.physical_organize_success``): both shoes touching the rack and not the table, each footprint's
centre (the canonical origin) over the shelf's top face, upright, released, at rest, toes the same way.
The keypoint verdict recorded beside it (``success.organize_success``, the sole's keypoint): both shoes
rest on the shelf's top face, upright, released, at rest,
their toes pointing the same way (within 25 degrees).
"""

from __future__ import annotations

import numpy as np
import sapien
from mani_skill.utils.registration import register_env
from shapely.geometry import Polygon

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.goals import ShoeRack, build_goal
from affordgen_ops.sim.scene import AffordGenEnv, Region, TablePose
from affordgen_ops.sim.success import (
    OrganizeState,
    PhysicalOrganizeState,
    PhysicalShoeState,
    ShoeState,
    Verdict,
    apply,
    organize_success,
    physical_organize_success,
)

RACK_POSITION = (-0.12, 0.3)
TOE_DIRECTION = np.array([1.0, 0.0, 0.0])
#: Gap kept between the two shoes' footprints at the start (metres).
START_GAP_M = 0.02


@register_env(TASKS["shoe-organize"].env_id, max_episode_steps=800)
class ShoeOrganizeEnv(AffordGenEnv):
    TASK = "shoe-organize"
    NUM_OBJECTS = 2
    REGION_CENTERS = ((-0.2, -0.16), (0.0, -0.3))
    YAW_OFFSET_DEG = -60.0  # [0, 120] -> world yaw [-60, 60]: heels (-x) face the robot
    rack = ShoeRack()

    def _build_goal(self) -> None:
        self.goal = build_goal(self.scene, self.rack, sapien.Pose(p=[*RACK_POSITION, 0.0]), name="shoe_rack")

    def _object_regions(self) -> list[Region]:
        return [Region(c, self.task_spec.pose_range, self.YAW_OFFSET_DEG) for c in self.REGION_CENTERS]

    def _footprint(self, pose: TablePose, bounds: np.ndarray | None = None) -> Polygon:
        lo, hi = self.object_asset.load_mesh().bounds if bounds is None else bounds
        corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        m = pose.matrix()
        return Polygon(corners @ m[:2, :2].T + m[:2, 3]).buffer(START_GAP_M / 2)

    def sample_poses(self, rng: np.random.RandomState) -> list[TablePose]:
        """Sample both shoes; resample the farther one until the footprints are apart."""
        near, far = self._object_regions()
        first = near.sample(rng)
        shape = self._footprint(first)
        for _ in range(100):
            second = far.sample(rng)
            if not shape.intersects(self._footprint(second)):
                return [first, second]
        return [first, second]

    def poses_apart(self, poses: list[TablePose]) -> bool:
        """Whether the shoes' footprints (grown by ``START_GAP_M``) are apart, as ``sample_poses`` keeps them."""
        bounds = self.object_asset.load_mesh().bounds
        shapes = [self._footprint(p, bounds) for p in poses]
        return not any(a.intersects(b) for k, a in enumerate(shapes) for b in shapes[k + 1:])

    def shelf_matrix(self) -> np.ndarray:
        m = self.goal_matrix().copy()
        m[:3, 3] = apply(m, np.array([0.0, 0.0, self.rack.shelf_height]))
        return m

    def place_targets(self) -> list[np.ndarray]:
        """World positions of the two shoe places on the shelf (shelf_left, shelf_right)."""
        goal = self.goal_matrix()
        return [apply(goal, self.rack.keypoints()[k]) for k in ("shelf_left", "shelf_right")]

    def evaluate_state(self) -> Verdict:
        shoes = tuple(ShoeState(self.object_matrix(i), self.is_grasping(i), self.speeds(i)[0]) for i in range(2))
        return organize_success(
            OrganizeState(
                shoes=shoes,
                sole_point=self.object_asset.keypoint(self.task_spec.function_point),
                toe_direction=TOE_DIRECTION,
                shelf_pose=self.shelf_matrix(),
                shelf_half_size=np.array([self.rack.half_length, self.rack.half_depth - 0.02]),
            )
        )

    def shelf_half_size(self) -> np.ndarray:
        return np.array([self.rack.half_length, self.rack.half_depth - 0.02])

    def physical_verdict(self) -> Verdict:
        shoes = []
        for i in range(2):
            contacts = self.object_contacts(i)
            shoes.append(PhysicalShoeState(self.object_matrix(i), self.is_grasping(i), self.speeds(i)[0],
                                           contacts["goal"], contacts["table"]))
        return physical_organize_success(
            PhysicalOrganizeState(tuple(shoes), TOE_DIRECTION, self.shelf_matrix(), self.shelf_half_size())
        )
