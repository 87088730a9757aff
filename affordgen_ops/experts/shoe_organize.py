"""Shoe organizing expert: pick each shoe at its heel and place it on the rack, toe in, one after the other.

For the nearer shoe, then the farther one:
1. Grasp stage: the gripper comes down on the heel counter's top (``heel_grip``), closing across the
   counter's wall (along the shoe's length), fingers reaching a little way down the wall.
2. Transition: lift, then a collision-aware move (the other shoe and the rack are obstacles) to hold
   the shoe upright, toe pointing into the rack, its sole centre (``sole_center``) above its place.
3. Skill: lower the sole onto the shelf, release, back up.
"""

from __future__ import annotations

import contextlib

import numpy as np

from affordgen_ops.experts.base import Expert, translate
from affordgen_ops.experts.knife_cut import top_down_grasps
from affordgen_ops.experts.planning import PlanningError
from affordgen_ops.sim.shoe_organize import TOE_DIRECTION

Z = np.array([0.0, 0.0, 1.0])


class ShoeOrganizeExpert(Expert):
    ABOVE_SHELF_M = 0.05
    DROP_M = 0.008  #: released this far above the shelf
    HEEL_DEPTH_M = 0.018  #: how far below the heel counter's top the fingers close
    LIFT_M = 0.1
    current: int = 0

    def grasp_candidates(self) -> list[np.ndarray]:
        # across the heel counter's wall, which faces along the shoe's length (+x toward the toe)
        return top_down_grasps(
            self.mesh, self.asset.keypoint(self.spec.affording_point), depth=self.HEEL_DEPTH_M, closing=TOE_DIRECTION
        )

    def place_yaw(self) -> float:
        """World yaw that points the toe into the rack (the rack's +y)."""
        into = self.u.goal_matrix()[:3, 1]
        return float(np.arctan2(into[1], into[0]) - np.arctan2(TOE_DIRECTION[1], TOE_DIRECTION[0]))

    def place_pose(self, slot: np.ndarray, height: float) -> np.ndarray:
        yaw = self.place_yaw()
        c, s = np.cos(yaw), np.sin(yaw)
        out = np.eye(4)
        out[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        sole = self.asset.keypoint(self.spec.function_point)
        out[:3, 3] = slot + Z * height - out[:3, :3] @ sole
        return out

    def skill_check(self, in_hand: np.ndarray, q_lift: np.ndarray) -> list[np.ndarray] | None:
        slot = self.u.place_targets()[self.current]
        hand = np.linalg.inv(in_hand)
        saved = self.planner.obstacles
        self.planner.set_obstacles(self.static_points(exclude=(self.current,)))
        try:
            q1 = self.planner.ik(self.place_pose(slot, self.ABOVE_SHELF_M) @ hand, q_lift)
            q2 = None if q1 is None else self.planner.ik(self.place_pose(slot, self.DROP_M) @ hand, q1, use_env=False)
            return None if q2 is None else [q1, q2]
        finally:
            self.planner.set_obstacles(saved)

    def place(self, i: int) -> None:
        self.current = i
        in_hand = self.pick(self.choose_grasp(i), i=i)
        slot = self.u.place_targets()[i]
        self.planner.set_obstacles(self.static_points(exclude=(i,)))
        self.transit(self.place_pose(slot, self.ABOVE_SHELF_M) @ np.linalg.inv(in_hand))
        hand = np.linalg.inv(self.tcp_to_object(i))  # re-measured grip
        self.mark_skill_start(i)
        self.move(
            self.place_pose(slot, self.DROP_M) @ hand,
            use_env=False,
            methods=("screw", "line"),
            settle=2,
            check_hold=False,
        )
        self.release(retreat=0.0)
        self.mark_skill_end()
        up = translate(self.u.tcp_matrix(), [0.0, 0.0, 0.08])
        with contextlib.suppress(PlanningError):  # placed; a failed retreat does not undo it
            self.move(up, use_env=False, methods=("screw", "line"))
        self.runner.hold(10)

    def script(self) -> None:
        for i in range(len(self.u.objects)):
            self.place(i)
        self.runner.hold(20)
