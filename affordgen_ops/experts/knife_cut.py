"""Knife cutting expert: top-down grasp of the handle, roll the blade edge-down, lower it onto the food.

1. Grasp stage: the gripper comes down on the handle at the affording point (``handle_center``),
   closing across the handle's width; the fingertips stay clear of the table.
2. Transition: lift, then a collision-aware move to hold the knife rolled a quarter turn about its
   long axis -- the edge (``-y``) down, the blade's plane across the food's long axis -- with the
   function point (``blade_edge_mid``) a few centimetres above the food's top.
3. Skill: lower the edge straight down into contact with the food and press briefly.

Saw cutting (``saw_cut.py``) is this expert with the saw.
"""

from __future__ import annotations

import numpy as np
import trimesh

from affordgen_ops.experts.base import Expert, chord_center, flip_closing, grasp_frame, rot_axis
from affordgen_ops.experts.planning import PlanningError
from affordgen_ops.sim.success import apply

Z = np.array([0.0, 0.0, 1.0])
#: Fingertips reach this far past the TCP along the approach (Panda hand in ManiSkill, measured).
FINGERTIP_BEYOND_TCP_M = 0.0095


def narrowest_direction(mesh, center: np.ndarray, step_deg: float = 10.0) -> np.ndarray:
    """The horizontal direction in which the solid around ``center`` is thinnest (where fingers close).

    Rays from the centre both ways along each candidate direction: the width is the distance between
    where they leave the solid.
    """
    best = (np.inf, np.array([0.0, 1.0, 0.0]))
    for angle in np.radians(np.arange(0.0, 180.0, step_deg)):
        d = np.array([np.cos(angle), np.sin(angle), 0.0])
        hits, rays, _ = mesh.ray.intersects_location([center, center], [d, -d], multiple_hits=True)
        width = 0.0
        for k in (0, 1):
            dist = np.linalg.norm(hits[rays == k] - center, axis=1) if len(hits) else np.zeros(0)
            width += float(dist.min()) if len(dist) else np.inf
        if width < best[0]:
            best = (width, d)
    return best[1]


def top_down_grasps(
    mesh,
    point: np.ndarray,
    clearance: float = 0.004,
    depth: float | None = None,
    window: float = 0.015,
    closing: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Object-frame TCP poses coming straight down on the solid at (or nearest to) ``point``.

    The TCP goes to the middle of the solid under the point -- a handle's centre -- or ``depth`` below
    the point when given (the top of a wall); if the point lies over a hole (a D-handle's keypoint inside
    its loop) it moves to the nearest solid. The fingers close across the narrow way of the solid found
    there (``narrowest_direction``) unless ``closing`` is given, and the fingertips
    never go below ``clearance`` above the table.
    """
    point = np.asarray(point, dtype=float)
    samples, _ = trimesh.sample.sample_surface_even(mesh, 20000, seed=0)
    center = chord_center(mesh, point, -Z, max_depth=0.1) if depth is None else point - Z * depth
    if center is None:  # over a hole: the nearest solid at the point's height
        near = samples[np.abs(samples[:, 2] - point[2]) < window]
        nearest = near[np.argmin(np.linalg.norm(near[:, :2] - point[:2], axis=1))]
        probe = np.array([nearest[0], nearest[1], point[2] + 0.01])
        center = chord_center(mesh, probe, -Z, max_depth=0.1)
        center = nearest.copy() if center is None else center
    closing = narrowest_direction(mesh, center) if closing is None else np.asarray(closing, dtype=float)
    center = center.copy()
    center[2] = max(center[2], FINGERTIP_BEYOND_TCP_M + clearance)
    frame = grasp_frame(-Z, closing, center)
    return [frame, flip_closing(frame)]


class CutExpert(Expert):
    ABOVE_FOOD_M = 0.035
    PRESS_M = 0.006  #: how far below the food's top the edge is aimed (the food stops it)
    HOLD_STEPS = 10

    def grasp_candidates(self) -> list[np.ndarray]:
        return top_down_grasps(self.mesh, self.asset.keypoint(self.spec.affording_point))

    def skill_check(self, in_hand: np.ndarray, q_lift: np.ndarray) -> list[np.ndarray] | None:
        found = self.cut_yaw(in_hand, q_lift, return_solutions=True)
        return None if found is None else found[1]

    def cut_yaw(self, in_hand: np.ndarray, qpos: np.ndarray, return_solutions: bool = False):
        """A yaw of the knife across the food at which both the pose above the food and the press are reachable
        (with the IK solutions if ``return_solutions``), or None."""
        hand = np.linalg.inv(in_hand)
        food_x = self.u.goal_matrix()[:3, 0]
        across = np.arctan2(food_x[1], food_x[0]) - np.pi / 2  # the knife's long axis across the food
        saved = self.planner.obstacles
        self.planner.set_obstacles(self.static_points(exclude=(0,)))
        try:
            for yaw in across + np.radians([0.0, 180.0, 15.0, -15.0, 195.0, 165.0]):
                q = self.planner.ik(self.cut_object_pose(self.ABOVE_FOOD_M, yaw) @ hand, qpos)
                q2 = (
                    None
                    if q is None
                    else self.planner.ik(self.cut_object_pose(-self.PRESS_M, yaw) @ hand, q, use_env=False)
                )
                if q2 is not None:
                    return (yaw, [q, q2]) if return_solutions else yaw
            return None
        finally:
            self.planner.set_obstacles(saved)

    def cut_object_pose(self, height: float, yaw: float) -> np.ndarray:
        """Object pose with the edge down, the blade across the food, the edge point ``height`` above its top."""
        food = self.u.goal_matrix()
        top = apply(food, self.u.food.keypoints()["top_center"])
        rolled = rot_axis(np.array([np.cos(yaw), np.sin(yaw), 0.0]), np.pi / 2)
        c, s = np.cos(yaw), np.sin(yaw)
        rot = rolled @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out = np.eye(4)
        out[:3, :3] = rot
        edge = self.asset.keypoint(self.spec.function_point)
        out[:3, 3] = top + Z * height - rot @ edge
        return out

    def script(self) -> None:
        grasp = self.choose_grasp()
        in_hand = self.pick(grasp)
        yaw = self.cut_yaw(in_hand, self.planner.current_qpos())
        if yaw is None:
            raise PlanningError("no reachable pose above the food with the edge down")
        self.planner.set_obstacles(self.static_points(exclude=(0,)))
        self.transit(self.cut_object_pose(self.ABOVE_FOOD_M, yaw) @ np.linalg.inv(in_hand))
        hand = np.linalg.inv(self.tcp_to_object())  # re-measured grip
        self.move(self.cut_object_pose(self.ABOVE_FOOD_M, yaw) @ hand, methods=("screw", "line"))
        self.mark_skill_start()
        self.move(
            self.cut_object_pose(-self.PRESS_M, yaw) @ hand,
            use_env=False,
            methods=("screw", "line"),
            settle=2,
            check_hold=False,
        )
        self.runner.hold(self.HOLD_STEPS)
        self.mark_skill_end()


class KnifeCutExpert(CutExpert):
    pass
