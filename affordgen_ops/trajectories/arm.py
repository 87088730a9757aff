"""The arm planner generation uses: the experts' ``ArmPlanner``, with the grasped object kept off the arm.

``experts.planning.ArmPlanner`` checks an attached object against the scene's obstacle points (mplib
0.1.1 does not) but not against the robot's own links. An expert carries its object in calm, chosen
poses; generation replays a skill fixed relative to the goal from any start yaw, so a transition may
turn the hand half a turn with a teapot in it, and in probes the arm's forearm then swept through the
teapot and knocked it out of the fingers. ``GenerationArmPlanner.attached_collides`` -- which every
collision check of the parent (IK, screw, joint line, RRT) already calls while something is attached --
also tests points on the arm's links (base to wrist; the hand and fingers hold the object and are left
out) against the object's convex hulls.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.experts.planning import ArmPlanner, PlanningConfig, surface_points
from affordgen_ops.sim.scene import actor_matrix, pose_matrix

#: Links whose surfaces must stay out of the grasped object (the hand and fingers are meant to touch it).
ARM_LINKS = tuple(f"panda_link{i}" for i in range(8))
LINK_POINT_SPACING_M = 0.015


class GenerationArmPlanner(ArmPlanner):
    """``ArmPlanner`` whose attached-object check includes the arm's own links."""

    def __init__(self, env, config: PlanningConfig | None = None) -> None:
        from mani_skill.utils.geometry.trimesh_utils import get_component_meshes

        super().__init__(env, config or PlanningConfig())
        self._base = actor_matrix(self.env.agent.robot)
        self._link_points: list[tuple[int, np.ndarray, np.ndarray, float]] = []  # (index, points, centre, radius)
        for link in self.env.agent.robot.links:
            name = link.get_name()
            if name not in ARM_LINKS:
                continue
            meshes = get_component_meshes(link._objs[0])
            if not meshes:
                continue
            import trimesh

            merged = trimesh.util.concatenate(meshes)
            points = surface_points(merged, np.eye(4), LINK_POINT_SPACING_M)
            centre = points.mean(axis=0)
            radius = float(np.linalg.norm(points - centre, axis=1).max())
            self._link_points.append((self.planner.link_name_2_idx[name], points, centre, radius))

    def attached_collides(self, arm_q: np.ndarray) -> bool:
        if super().attached_collides(arm_q):
            return True
        return self.attached and self.object_hits_arm(arm_q)

    def object_hits_arm(self, arm_q: np.ndarray) -> bool:
        """Whether any arm link's surface lies inside the attached object (grown by the point radius)."""
        model = self.planner.pinocchio_model
        model.compute_forward_kinematics(self.planner.pad_qpos(np.array(arm_q, dtype=float)))
        tcp = self._base @ _pose(model.get_link_pose(self.planner.move_group_link_id))
        obj = tcp @ self._tcp_to_object
        obj_centre = obj[:3, :3] @ self._attached_center + obj[:3, 3]
        margin = self.config.point_radius_m
        for index, points, centre, radius in self._link_points:
            link = self._base @ _pose(model.get_link_pose(index))
            reach = radius + self._attached_radius + margin
            if np.linalg.norm(link[:3, :3] @ centre + link[:3, 3] - obj_centre) > reach:
                continue
            world = points @ link[:3, :3].T + link[:3, 3]
            local = (world - obj[:3, 3]) @ obj[:3, :3]
            for normals, offsets in self._hull_planes:
                if np.any(np.all(local @ normals.T - offsets <= margin, axis=1)):
                    return True
        return False


def _pose(pq) -> np.ndarray:
    pq = np.asarray(pq, dtype=float)
    return pose_matrix(pq[:3], pq[3:])
