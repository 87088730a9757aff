"""The arm planner generation uses: the experts' ``ArmPlanner`` with a faster grasped-object check.

``experts.planning.ArmPlanner`` tests an attached object's convex hulls against the scene's obstacle
points and, with ``PlanningConfig.check_arm_links``, against the arm's own links (generation turns the
hand far more than an expert does -- a skill replayed relative to the goal from any start yaw -- and a
forearm sweeping through a teapot knocked it out of the fingers in probes). It tests every point against
every hull's every triangle; a saw decomposes into dozens of hulls (its teeth), which made each check
tens of milliseconds and a transition tens of seconds. ``GenerationArmPlanner.attached_collides`` gives
the same answer from each hull's distinct face planes, testing only the points within the hull's
bounding sphere.
"""

from __future__ import annotations

import numpy as np
import trimesh

from affordgen_ops.experts.planning import ARM_LINKS, ArmPlanner, PlanningConfig, collision_meshes, surface_points

LINK_POINT_SPACING_M = 0.015


class GenerationArmPlanner(ArmPlanner):
    """``ArmPlanner`` whose attached-object test prunes by hull bounding spheres and merged face planes."""

    def __init__(self, env, config: PlanningConfig | None = None) -> None:
        super().__init__(env, config or PlanningConfig(check_arm_links=True))
        self._fast_hulls: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] = []
        self._links: list[tuple[int, np.ndarray, np.ndarray, float]] | None = None

    def attach(self, hulls: list[trimesh.Trimesh], tcp_to_object: np.ndarray) -> None:
        super().attach(hulls, tcp_to_object)
        self._fast_hulls = []
        for hull in hulls:
            normals = np.asarray(hull.face_normals, dtype=float)
            offsets = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles_center, dtype=float))
            planes = np.unique(np.round(np.column_stack([normals, offsets]), 7), axis=0)
            vertices = np.asarray(hull.vertices, dtype=float)
            centre = vertices.mean(axis=0)
            self._fast_hulls.append((planes[:, :3], planes[:, 3], centre,
                                     float(np.linalg.norm(vertices - centre, axis=1).max())))

    def _inside(self, local: np.ndarray) -> bool:
        """Whether any point (object frame) lies inside a hull grown by the point radius."""
        margin = self.config.point_radius_m
        for normals, offsets, centre, radius in self._fast_hulls:
            near = local[np.einsum("ij,ij->i", local - centre, local - centre) < (radius + margin) ** 2]
            if len(near) and bool(np.any(np.all(near @ normals.T - offsets <= margin, axis=1))):
                return True
        return False

    def attached_collides(self, arm_q: np.ndarray) -> bool:
        if not self.attached:
            return False
        obj = self.fk(arm_q) @ self._tcp_to_object
        margin = self.config.point_radius_m
        if self._tree is not None:
            centre = obj[:3, :3] @ self._attached_center + obj[:3, 3]
            near = self._tree.query_ball_point(centre, self._attached_radius + margin)
            if near and self._inside((self.obstacles[near] - obj[:3, 3]) @ obj[:3, :3]):
                return True
        return self.config.check_arm_links and self._hits_arm(arm_q, obj)

    def _hits_arm(self, arm_q: np.ndarray, obj: np.ndarray) -> bool:
        """Whether an arm link's surface (base to wrist; the hand and fingers hold the object) is inside it."""
        from affordgen_ops.sim.scene import actor_matrix

        if self._links is None:
            self._links = []
            for link in self.env.agent.robot.links:
                meshes = collision_meshes(link) if link.get_name() in ARM_LINKS else []
                if meshes:
                    points = surface_points(trimesh.util.concatenate(meshes), np.eye(4), LINK_POINT_SPACING_M)
                    centre = points.mean(axis=0)
                    self._links.append((self.planner.link_name_2_idx[link.get_name()], points, centre,
                                        float(np.linalg.norm(points - centre, axis=1).max())))
            self._robot_base = actor_matrix(self.env.agent.robot)
        model = self.planner.pinocchio_model
        model.compute_forward_kinematics(self.planner.pad_qpos(np.array(arm_q, dtype=float)))
        obj_centre = obj[:3, :3] @ self._attached_center + obj[:3, 3]
        margin = self.config.point_radius_m
        for index, points, centre, radius in self._links:
            link = self._robot_base @ pose7_matrix(model.get_link_pose(index))
            reach = radius + self._attached_radius + margin
            if np.linalg.norm(link[:3, :3] @ centre + link[:3, 3] - obj_centre) > reach:
                continue
            world = points @ link[:3, :3].T + link[:3, 3]
            if self._inside((world - obj[:3, 3]) @ obj[:3, :3]):
                return True
        return False


def pose7_matrix(pq) -> np.ndarray:
    """4x4 of [x, y, z, qw, qx, qy, qz] (mplib's and pinocchio's layout), without scipy's overhead: it is
    called for every link of every configuration a planner checks."""
    x, y, z, w, i, j, k = (float(v) for v in pq)
    n = w * w + i * i + j * j + k * k
    s = 2.0 / n if n > 0 else 0.0
    return np.array([
        [1 - s * (j * j + k * k), s * (i * j - k * w), s * (i * k + j * w), x],
        [s * (i * j + k * w), 1 - s * (i * i + k * k), s * (j * k - i * w), y],
        [s * (i * k - j * w), s * (j * k + i * w), 1 - s * (i * i + j * j), z],
        [0.0, 0.0, 0.0, 1.0],
    ])
