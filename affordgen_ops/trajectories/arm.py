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

from affordgen_ops.experts.planning import (
    ARM_LINKS,
    COLLISION_BATCH,
    ArmPlanner,
    PlanningConfig,
    collision_meshes,
    pose7_matrices,
    pose7_matrix,
    surface_points,
)

LINK_POINT_SPACING_M = 0.015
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
        self._box_lo = np.zeros(3)  #: the box bounding every grown hull (``_grown_hull_box``), object frame
        self._box_hi = np.zeros(3)
        self._links: list[tuple[int, np.ndarray, np.ndarray, float]] | None = None
        self._obstacles_sq = np.zeros(0)  #: each obstacle point's squared norm (``_near_points``)

    def set_obstacles(self, points: np.ndarray) -> None:
        super().set_obstacles(points)
        self._obstacles_sq = np.einsum("ij,ij->i", self.obstacles, self.obstacles)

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
        boxes = [_grown_hull_box(normals.T, offsets, centre, np.sqrt(r))
                 for (normals, offsets), centre, r in zip(self._hull_planes, centres, reach, strict=True)]
        if boxes:
            self._box_lo = np.min([lo for lo, _ in boxes], axis=0)
            self._box_hi = np.max([hi for _, hi in boxes], axis=0)

    def _inside(self, local: np.ndarray) -> bool:
        """Whether any point (object frame) lies inside a hull grown by the point radius: within the hull's
        bounding sphere and on the inner side of (or within the margin of) each of its face planes. The
        spheres are tested for every point and hull in one matrix product, the planes only for the hulls
        some point is near (a saw's teeth: dozens of small hulls, most far from any point). Points outside
        the box bounding every grown hull are dropped first (``_grown_hull_box``): the held object's bounding
        sphere, which gathers the points, is mostly empty around a long, thin blade."""
        if not len(self._hull_planes) or not len(local):
            return False
        local = local[np.all((local >= self._box_lo) & (local <= self._box_hi), axis=1)]
        if not len(local):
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
        for first in range(0, len(arm_qs), COLLISION_BATCH):
            if self._inside(self._near_points(arm_qs[first: first + COLLISION_BATCH])):
                return True
        return False

    def _near_points(self, arm_qs: list[np.ndarray]) -> np.ndarray:
        """Every point that could be inside the held object at one of ``arm_qs``, each in the object's
        frame at its configuration: the obstacle points within its bounding sphere and (``check_arm_links``)
        the points of the arm links whose bounding spheres reach it, gathered as ``_obstacles_near`` and
        ``_links_near`` gather them but for all the configurations at once (a KD-tree query and a dozen
        small matrix products per configuration cost more than the test itself)."""
        model = self.planner.pinocchio_model
        if self.config.check_arm_links:
            self._ensure_links()
        links = self._links if self.config.check_arm_links else []
        poses, link_poses = [], []
        for arm_q in arm_qs:
            poses.append(self._object_pose_at(arm_q))
            link_poses.extend(model.get_link_pose(index) for index, *_ in links)
        poses = np.asarray(poses).reshape(-1, 4, 4)
        centres = poses[:, :3, :3] @ self._attached_center + poses[:, :3, 3]  # (B, 3) the object's spheres
        parts = []
        if self._tree is not None and len(poses):
            reach = self._attached_radius + self.config.point_radius_m
            squared = (self._obstacles_sq[:, None] - 2.0 * (self.obstacles @ centres.T)
                       + np.einsum("ij,ij->i", centres, centres)[None])  # (N, B)
            near = squared <= reach * reach
            for b in np.flatnonzero(near.any(axis=0)):
                parts.append((self.obstacles[near[:, b]] - poses[b, :3, 3]) @ poses[b, :3, :3])
        if links and len(poses):
            frames = (self._robot_base @ pose7_matrices(np.asarray(link_poses))).reshape(len(poses), len(links), 4, 4)
            link_centres = np.einsum("blij,lj->bli", frames[..., :3, :3], self._link_centres) + frames[..., :3, 3]
            apart = np.linalg.norm(link_centres - centres[:, None], axis=-1)  # (B, L)
            reach = self._link_radii + self._attached_radius + self.config.point_radius_m
            # and the link's sphere meets the box of the grown hulls: no point of a link that misses it
            # could pass ``_inside``'s box
            local = np.einsum("blj,bji->bli", link_centres - poses[:, None, :3, 3], poses[:, :3, :3])
            gap = np.maximum(np.maximum(self._box_lo - local, local - self._box_hi), 0.0)
            meets = np.linalg.norm(gap, axis=-1) <= self._link_radii + 1e-6
            for b, k in np.argwhere((apart <= reach) & meets):
                frame, rotation, origin = frames[b, k], poses[b, :3, :3], poses[b, :3, 3]
                parts.append((links[k][1] @ frame[:3, :3].T + frame[:3, 3] - origin) @ rotation)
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
        self._link_centres = np.asarray([centre for _, _, centre, _ in self._links]).reshape(-1, 3)
        self._link_radii = np.asarray([radius for *_, radius in self._links])


def _grown_hull_box(normals: np.ndarray, offsets: np.ndarray, centre: np.ndarray,
                    reach: float) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned box (lo, hi) holding every point ``GenerationArmPlanner._inside`` can find inside one
    hull: within ``reach`` of ``centre`` and on the inner side of each grown face plane (``normals`` (F, 3),
    ``offsets`` (F,)). The sphere's box, cut to the grown polytope's where qhull can intersect its planes
    (the hull's centre lies strictly inside them: they are grown by the margin); a little slack keeps qhull's
    rounding from cutting a point on a face off."""
    from scipy.spatial import HalfspaceIntersection, QhullError

    lo, hi = centre - reach, centre + reach
    try:
        corners = HalfspaceIntersection(np.column_stack([normals, -offsets]), centre).intersections
    except (QhullError, ValueError):
        return lo, hi
    slack = 1e-6
    return np.maximum(lo, corners.min(axis=0) - slack), np.minimum(hi, corners.max(axis=0) + slack)
