"""Mug hanging expert: side grasp of the handle's outer bar, thread the handle's hole onto the prong, release.

1. Grasp stage: as for the teapot (``teapot_pour.side_handle_grasps``), the fingers stopping short of
   the hole so that the prong has room to pass between them and the body.
2. Transition: lift, then a collision-aware move to hold the hole (the function point,
   ``handle_hole``) on the prong's axis a few centimetres beyond its tip, the loop's plane across it.
3. Skill: slide the hole along the prong to past its middle, lower it until the loop's top rests on
   the prong, open the gripper, back away, and let the mug settle (angular damping 2, stack notes).

Handbag hanging (``handbag_hang.py``) is this expert with a top-down grasp of the bag's handle.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.experts.base import Expert
from affordgen_ops.experts.planning import PlanningError
from affordgen_ops.experts.teapot_pour import side_handle_grasps
from affordgen_ops.sim.mug_hang import LOOP_AXIS

Z = np.array([0.0, 0.0, 1.0])


class HangExpert(Expert):
    BEYOND_TIP_M = 0.05  #: where threading starts, past the prong's tip along its axis
    THREAD_FRACTION = 0.45  #: how far along the prong (from its base) the hole ends
    SETTLE_STEPS = 100
    LIFT_M = 0.12

    def grasp_candidates(self) -> list[np.ndarray]:
        return side_handle_grasps(self.mesh, self.asset.keypoint(self.spec.affording_point), depth=0.0)

    def lower_by(self) -> float:
        """How far to lower the hole below the prong's axis so the loop's top inner edge rests on the prong.

        The mesh says where that edge is: a ray up from the hole meets it.
        """
        hole = self.asset.keypoint(self.spec.function_point)
        hits, _, _ = self.mesh.ray.intersects_location([hole], [Z], multiple_hits=False)
        clear = float(np.min(hits[:, 2] - hole[2])) if len(hits) else self.u.hole_radius() * 0.5
        return max(0.0, clear - self.u.rack.prong_radius - 0.004)

    def object_pose_at(self, hole_world: np.ndarray, side: float) -> np.ndarray:
        """Object pose (upright) with its hole at ``hole_world`` and its loop's axis along the prong."""
        base, tip = self.u.prong_world()
        along = tip - base
        along_h = np.array([along[0], along[1], 0.0]) / np.linalg.norm(along[:2])
        axis_canon = LOOP_AXIS / np.linalg.norm(LOOP_AXIS)
        # rotation about z taking the canonical loop axis onto +/- the prong's horizontal direction
        target = along_h * side
        yaw = np.arctan2(target[1], target[0]) - np.arctan2(axis_canon[1], axis_canon[0])
        c, s = np.cos(yaw), np.sin(yaw)
        out = np.eye(4)
        out[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        hole = self.asset.keypoint(self.spec.function_point)
        out[:3, 3] = hole_world - out[:3, :3] @ hole
        return out

    def thread_waypoints(self) -> list[np.ndarray]:
        """World positions of the hole: beyond the tip, along the prong, lowered onto it."""
        base, tip = self.u.prong_world()
        direction = (tip - base) / np.linalg.norm(tip - base)
        start = tip + direction * self.BEYOND_TIP_M + Z * 0.004
        inside = base + (tip - base) * self.THREAD_FRACTION + Z * 0.004
        rest = inside - Z * self.lower_by()
        return [start, inside, rest]

    def thread_plan(self, in_hand: np.ndarray, qpos: np.ndarray) -> tuple[float, list[np.ndarray]] | None:
        """Which side of the prong the object hangs from (+1/-1) and the IK solutions of the threading, or None."""
        hand = np.linalg.inv(in_hand)
        saved = self.planner.obstacles
        self.planner.set_obstacles(self.static_points(exclude=(0,)))
        try:
            for side in (1.0, -1.0):
                poses = [self.object_pose_at(p, side) @ hand for p in self.thread_waypoints()]
                q = self.planner.ik(poses[0], qpos)
                solutions = [] if q is None else [q]
                for pose in poses[1:]:
                    q = None if q is None else self.planner.ik(pose, q, use_env=False)
                    if q is not None:
                        solutions.append(q)
                if q is not None:
                    return side, solutions
            return None
        finally:
            self.planner.set_obstacles(saved)

    def skill_check(self, in_hand: np.ndarray, q_lift: np.ndarray) -> list[np.ndarray] | None:
        plan = self.thread_plan(in_hand, q_lift)
        return None if plan is None else plan[1]

    def script(self) -> None:
        in_hand = self.pick(self.choose_grasp())
        plan = self.thread_plan(in_hand, self.planner.current_qpos())
        if plan is None:
            raise PlanningError("no reachable pose to thread the handle onto the prong")
        side = plan[0]
        waypoints = self.thread_waypoints()
        self.planner.set_obstacles(self.static_points(exclude=(0,)))
        self.transit(self.object_pose_at(waypoints[0], side) @ np.linalg.inv(in_hand))
        # The grip may have shifted on the way (a long swing of the arm turns the mug in the fingers a
        # little), and the threading planned for the old grip may no longer be reachable: plan it again
        # for the grip as it is, and if that needs the other side of the prong, go there first.
        regrip = self.thread_plan(self.tcp_to_object(), self.planner.current_qpos())
        if regrip is None:
            raise PlanningError("no reachable pose to thread the handle onto the prong with the grip as it is")
        self.planner.set_obstacles(self.static_points(exclude=(0,)))
        if regrip[0] != side:
            side = regrip[0]
            self.transit(self.object_pose_at(waypoints[0], side) @ np.linalg.inv(self.tcp_to_object()))
        hand = np.linalg.inv(self.tcp_to_object())
        self.move(self.object_pose_at(waypoints[0], side) @ hand, methods=("screw", "line"), settle=2)
        self.mark_skill_start()
        hand = np.linalg.inv(self.tcp_to_object())
        for p in waypoints[1:]:  # the prong takes the weight: the fingers' grip may loosen, as intended
            self.move(
                self.object_pose_at(p, side) @ hand,
                use_env=False,
                methods=("screw", "line"),
                settle=2,
                check_hold=False,
            )
        self.release(retreat=0.06)
        self.settle()
        self.mark_skill_end()

    def settle(self) -> None:
        """Wait (up to ``SETTLE_STEPS`` more) until the released object comes to rest."""
        self.runner.hold(20)
        for _ in range(self.SETTLE_STEPS // 5):
            lin, ang = self.u.speeds()
            if lin < 0.01 and ang < 0.2:
                break
            self.runner.hold(5)


class MugHangExpert(HangExpert):
    pass
