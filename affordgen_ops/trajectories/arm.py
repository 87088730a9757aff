"""The arm planner generation uses: the experts' ``ArmPlanner`` with a faster grasped-object check.

``experts.planning.ArmPlanner`` tests an attached object's convex hulls against the scene's obstacle
points and, with ``PlanningConfig.check_arm_links``, against the arm's own links (generation turns the
hand far more than an expert does -- a skill replayed relative to the goal from any start yaw -- and a
forearm sweeping through a teapot knocked it out of the fingers in probes). It tests every point against
every hull's every triangle; a saw decomposes into dozens of hulls (its teeth), which made each check
tens of milliseconds and a transition tens of seconds. ``GenerationArmPlanner.attached_collides`` gives
the same answer from each hull's distinct face planes, testing only the points within the hull's
bounding sphere: the spheres for every point and hull in one matrix product, the planes of the hulls
some point is near, and a path's configurations together (``attached_collides_any``). A check is the
inner loop of every transition (thousands per attempt), so this is much of planning's cost.
"""

from __future__ import annotations

import numpy as np
import trimesh

from affordgen_ops.experts.planning import ARM_LINKS, ArmPlanner, PlanningConfig, collision_meshes, surface_points

LINK_POINT_SPACING_M = 0.015
#: Configurations of a path whose points are tested together (bounds the stacked points' memory)
PATH_BATCH = 16
#: Point-plane tests in one matrix product of ``_inside``: a few megabytes, where a path's thousands of
#: points against a knife's 1,400 planes at once would allocate hundreds and run slower
PLANE_TESTS = 400_000


class GenerationArmPlanner(ArmPlanner):
    """``ArmPlanner`` whose attached-object test prunes by hull bounding spheres and merged face planes."""

    def __init__(self, env, config: PlanningConfig | None = None) -> None:
        super().__init__(env, config or PlanningConfig(check_arm_links=True))
        #: per hull: its distinct face normals (3, F) and their offsets grown by the margin (F,)
        self._hull_planes: list[tuple[np.ndarray, np.ndarray]] = []
        self._hull_centres = np.zeros((0, 3))  #: (H, 3) bounding spheres' centres, and squared radii grown
        self._hull_reach_sq = np.zeros(0)  #: by the margin
        self._hull_centres_sq = np.zeros(0)
        self._links: list[tuple[int, np.ndarray, np.ndarray, float]] | None = None

    def attach(self, hulls: list[trimesh.Trimesh], tcp_to_object: np.ndarray) -> None:
        super().attach(hulls, tcp_to_object)
        margin = self.config.point_radius_m
        planes, centres, reach = [], [], []
        for hull in hulls:
            normals = np.asarray(hull.face_normals, dtype=float)
            offsets = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles_center, dtype=float))
            planes.append(np.unique(np.round(np.column_stack([normals, offsets]), 7), axis=0))
            vertices = np.asarray(hull.vertices, dtype=float)
            centre = vertices.mean(axis=0)
            centres.append(centre)
            reach.append((float(np.linalg.norm(vertices - centre, axis=1).max()) + margin) ** 2)
        self._hull_planes = [(np.ascontiguousarray(p[:, :3].T), p[:, 3] + margin) for p in planes]
        self._hull_centres = np.asarray(centres).reshape(-1, 3)
        self._hull_reach_sq = np.asarray(reach)
        self._hull_centres_sq = np.einsum("ij,ij->i", self._hull_centres, self._hull_centres)

    def _inside(self, local: np.ndarray) -> bool:
        """Whether any point (object frame) lies inside a hull grown by the point radius: within the hull's
        bounding sphere and on the inner side of (or within the margin of) each of its face planes. The
        spheres are tested for every point and hull in one matrix product, the planes only for the hulls
        some point is near (a saw's teeth: dozens of small hulls, most far from any point)."""
        if not len(self._hull_planes) or not len(local):
            return False
        squared = (np.einsum("ij,ij->i", local, local)[:, None] - 2.0 * (local @ self._hull_centres.T)
                   + self._hull_centres_sq[None])
        near = squared < self._hull_reach_sq  # (N, H)
        for h in np.flatnonzero(near.any(axis=0)):
            normals, offsets = self._hull_planes[h]
            points = local[near[:, h]]
            block = max(1, PLANE_TESTS // len(offsets))  # cache-sized products, and out at the first hit
            for first in range(0, len(points), block):
                if np.any(np.all(points[first: first + block] @ normals <= offsets, axis=1)):
                    return True
        return False

    def attached_collides(self, arm_q: np.ndarray) -> bool:
        if not self.attached:
            return False
        obj = self._object_pose_at(np.asarray(arm_q, dtype=float))
        near = self._obstacles_near(obj)
        if near is not None and self._inside(near):
            return True
        return self.config.check_arm_links and any(self._inside(points) for points in self._links_near(obj))

    def attached_collides_any(self, arm_qs) -> bool:
        """``attached_collides`` over a path's configurations at once: their object poses, the obstacle
        points near each and the arm links' points near each, all tested in one ``_inside`` per batch."""
        if not self.attached:
            return False
        arm_qs = [np.asarray(q, dtype=float) for q in arm_qs]
        for first in range(0, len(arm_qs), PATH_BATCH):
            if self._inside(self._near_points(arm_qs[first: first + PATH_BATCH])):
                return True
        return False

    def _near_points(self, arm_qs: list[np.ndarray]) -> np.ndarray:
        """Every point that could be inside the held object at one of ``arm_qs``, each in the object's
        frame at its configuration: ``_obstacles_near`` and (``check_arm_links``) ``_links_near``."""
        parts = []
        for arm_q in arm_qs:
            obj = self._object_pose_at(arm_q)
            near = self._obstacles_near(obj)
            if near is not None:
                parts.append(near)
            if self.config.check_arm_links:
                parts.extend(self._links_near(obj))
        return np.vstack(parts) if parts else np.zeros((0, 3))

    def _object_pose_at(self, arm_q: np.ndarray) -> np.ndarray:
        """The held object's world pose at ``arm_q``, with the model's forward kinematics left at ``arm_q``
        for ``_links_near`` (the TCP pose as ``fk`` computes it)."""
        model = self.planner.pinocchio_model
        model.compute_forward_kinematics(self.planner.pad_qpos(np.array(arm_q, dtype=float)))
        return self._base @ pose7_matrix(model.get_link_pose(self.planner.move_group_link_id)) @ self._tcp_to_object

    def _obstacles_near(self, obj: np.ndarray) -> np.ndarray | None:
        """The obstacle points within the held object's bounding sphere at pose ``obj``, in its frame; None
        when there are none."""
        if self._tree is None:
            return None
        rotation, origin = obj[:3, :3], obj[:3, 3]
        near = self._tree.query_ball_point(rotation @ self._attached_center + origin,
                                           self._attached_radius + self.config.point_radius_m)
        return (self.obstacles[near] - origin) @ rotation if near else None

    def _links_near(self, obj: np.ndarray):
        """Yields, in the held object's frame at pose ``obj``, the surface points of each arm link (base to
        wrist; the hand and fingers hold the object) whose bounding sphere reaches it, at the configuration
        the model's forward kinematics was last computed for (``_object_pose_at``)."""
        self._ensure_links()
        model = self.planner.pinocchio_model
        rotation, origin = obj[:3, :3], obj[:3, 3]
        obj_centre = rotation @ self._attached_center + origin
        margin = self.config.point_radius_m
        for index, points, centre, radius in self._links:
            link = self._robot_base @ pose7_matrix(model.get_link_pose(index))
            reach = radius + self._attached_radius + margin
            if np.linalg.norm(link[:3, :3] @ centre + link[:3, 3] - obj_centre) > reach:
                continue
            yield (points @ link[:3, :3].T + link[:3, 3] - origin) @ rotation

    def _ensure_links(self) -> None:
        """The arm links' surface points (built on first use)."""
        from affordgen_ops.sim.scene import actor_matrix

        if self._links is not None:
            return
        self._links = []
        for link in self.env.agent.robot.links:
            meshes = collision_meshes(link) if link.get_name() in ARM_LINKS else []
            if meshes:
                points = np.array(surface_points(trimesh.util.concatenate(meshes), np.eye(4),
                                                 LINK_POINT_SPACING_M))  # a plain array: trimesh's
                # TrackedArray re-hashes on every operation, a quarter of a check's time
                centre = points.mean(axis=0)
                self._links.append((self.planner.link_name_2_idx[link.get_name()], points, centre,
                                    float(np.linalg.norm(points - centre, axis=1).max())))
        self._robot_base = actor_matrix(self.env.agent.robot)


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
