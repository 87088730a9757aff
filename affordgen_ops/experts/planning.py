"""Collision-aware motion planning for the scripted experts, on mplib (screw motions, joint lines, RRTConnect).

Every move asks for a target pose of the Panda's TCP (``panda_hand_tcp``: z toward the fingertips,
y the fingers' closing axis) and tries, in order: a screw motion (a straight Cartesian interpolation,
deterministic), a straight line in joint space to a deterministic IK solution, and RRTConnect to that
solution. The scene's fixed geometry (table top, goal object, objects not in hand) is a collision point
cloud; a grasped object is attached to the hand for checking. Paths are time-parameterised by TOPP-RA
at the control rate and executed through ``Runner``, which steps the environment and reports every step.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.scene import actor_matrix, matrix_to_pq

GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = -1.0
#: How much of the Panda's joint velocity and acceleration limits the expert uses.
VEL_SCALE = 0.55
ACC_SCALE = 0.55


class PlanningError(AffordGenError):
    """No collision-free motion to a target: the expert's episode fails with this reason."""


@dataclass(frozen=True)
class PlanningConfig:
    vel_scale: float = VEL_SCALE
    acc_scale: float = ACC_SCALE
    ik_attempts: int = 24  #: IK restarts (seeded) when the current configuration does not converge
    joint_step_rad: float = 0.02  #: resolution of collision checks along a joint-space line
    rrt_time_s: float = 2.0
    rrt_iterations: int = 1500  #: of the seeded RRT-Connect tried before OMPL's
    point_radius_m: float = 0.004  #: collision radius of every obstacle point
    #: Also keep the grasped object off the arm's own links (base to wrist). In probes a joint-space
    #: motion swept the forearm through a carried teapot and knocked it out of the fingers.
    check_arm_links: bool = False


DEFAULT_PLANNING = PlanningConfig()
#: What the experts plan with.
EXPERT_PLANNING = PlanningConfig(check_arm_links=True)
#: Links whose surfaces must stay out of a grasped object (the hand and fingers are meant to touch it).
ARM_LINKS = tuple(f"panda_link{i}" for i in range(8))
#: IK answers an ``ArmPlanner`` remembers (``_clik``): a few seconds of replanning's questions, a few MB
CLIK_MEMO_SIZE = 16384
#: Configurations of a checked joint path tested together (``ArmPlanner._path_in_collision``; the held
#: object's batched check too, where it bounds the stacked points' memory)
COLLISION_BATCH = 16


def coarse_to_fine(n: int) -> np.ndarray:
    """The indices ``0 .. n-1`` of a path's configurations, coarse to fine: the middle first, then the
    quarters, then the eighths (by the largest power of two dividing ``index + 1``), so that a prefix of
    any length is spread along the whole path."""
    place = np.arange(1, n + 1)
    return np.argsort(-(place & -place), kind="stable")


def pose7_matrix(pq) -> np.ndarray:
    """4x4 of [x, y, z, qw, qx, qy, qz] (mplib's and pinocchio's layout), in plain Python floats without
    scipy's overhead: it is called for every link of every configuration a planner checks."""
    x, y, z, w, i, j, k = (float(v) for v in pq)
    n = w * w + i * i + j * j + k * k
    s = 2.0 / n if n > 0 else 0.0
    return np.array(
        [
            [1 - s * (j * j + k * k), s * (i * j - k * w), s * (i * k + j * w), x],
            [s * (i * j + k * w), 1 - s * (i * i + k * k), s * (j * k - i * w), y],
            [s * (i * k - j * w), s * (j * k + i * w), 1 - s * (i * i + j * j), z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def pose7_matrices(pq: np.ndarray) -> np.ndarray:
    """``pose7_matrix`` of each row of ``pq`` (M, 7): (M, 4, 4), the same arithmetic elementwise."""
    pq = np.asarray(pq, dtype=float).reshape(-1, 7)
    x, y, z, w, i, j, k = pq.T
    n = w * w + i * i + j * j + k * k
    s = np.where(n > 0, 2.0 / np.where(n > 0, n, 1.0), 0.0)
    out = np.zeros((len(pq), 4, 4))
    out[:, 0] = np.stack([1 - s * (j * j + k * k), s * (i * j - k * w), s * (i * k + j * w), x], axis=1)
    out[:, 1] = np.stack([s * (i * j + k * w), 1 - s * (i * i + k * k), s * (j * k - i * w), y], axis=1)
    out[:, 2] = np.stack([s * (i * k - j * w), s * (j * k + i * w), 1 - s * (i * i + j * j), z], axis=1)
    out[:, 3, 3] = 1.0
    return out


def pose7(matrix: np.ndarray) -> np.ndarray:
    """[x, y, z, qw, qx, qy, qz] of a 4x4 (mplib's pose layout)."""
    p, q = matrix_to_pq(matrix)
    return np.concatenate([p, q])


def pose7s(matrices: np.ndarray) -> np.ndarray:
    """``pose7`` of each of (N, 4, 4) in one scipy call: the same values (scipy converts each matrix
    alike), without its per-call overhead, a fifth of a millisecond per IK target."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(matrices, dtype=float).reshape(-1, 4, 4)
    if not len(m):
        return np.zeros((0, 7))
    return np.column_stack([m[:, :3, 3], Rotation.from_matrix(m[:, :3, :3]).as_quat(scalar_first=True)])


def surface_points(mesh: trimesh.Trimesh, transform: np.ndarray, spacing: float = 0.008, seed: int = 0) -> np.ndarray:
    """Points covering a mesh's surface (about one per ``spacing`` squared), in the world."""
    count = int(np.clip(mesh.area / spacing**2, 64, 6000))
    points, _ = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    return points @ transform[:3, :3].T + transform[:3, 3]


def collision_meshes(actor) -> list[trimesh.Trimesh]:
    """An actor's (or link's) collision shapes as meshes in its own frame.

    ManiSkill's ``get_component_meshes`` builds cylinders along z, but PhysX's lie along their local x;
    this one builds each shape where PhysX has it.
    """
    import sapien.physx as physx

    from affordgen_ops.sim.scene import pose_matrix

    first = actor._objs[0]
    body = (
        first
        if isinstance(first, physx.PhysxRigidBaseComponent)
        else first.find_component_by_type(physx.PhysxRigidBaseComponent)
    )
    x_from_z = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    out = []
    for shape in body.collision_shapes:
        if isinstance(shape, physx.PhysxCollisionShapeBox):
            mesh = trimesh.creation.box(extents=2 * np.asarray(shape.half_size))
        elif isinstance(shape, physx.PhysxCollisionShapeCylinder):
            mesh = trimesh.creation.cylinder(radius=shape.radius, height=2 * shape.half_length)
            mesh.apply_transform(x_from_z)
        elif isinstance(shape, physx.PhysxCollisionShapeSphere):
            mesh = trimesh.creation.icosphere(radius=shape.radius)
        elif isinstance(shape, physx.PhysxCollisionShapeConvexMesh):
            mesh = trimesh.Trimesh(np.asarray(shape.get_vertices()) * np.asarray(shape.scale), shape.get_triangles())
        else:
            continue
        local = shape.get_local_pose()
        mesh.apply_transform(pose_matrix(local.p, local.q))
        out.append(mesh)
    return out


def actor_points(actor, spacing: float = 0.008) -> np.ndarray:
    """Surface points of a ManiSkill actor's collision shapes, in the world."""
    meshes = collision_meshes(actor)
    if not meshes:
        return np.zeros((0, 3))
    return surface_points(trimesh.util.concatenate(meshes), actor_matrix(actor), spacing)


def table_points(x_range=(-0.55, 0.45), y_range=(-0.6, 0.6), z: float = -0.006, spacing: float = 0.02) -> np.ndarray:
    xs = np.arange(x_range[0], x_range[1] + 1e-9, spacing)
    ys = np.arange(y_range[0], y_range[1] + 1e-9, spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)


class ArmPlanner:
    """mplib's planner for the environment's Panda, placed at the robot's base."""

    def __init__(self, env, config: PlanningConfig = DEFAULT_PLANNING) -> None:
        import mplib

        self.env = env.unwrapped
        self.config = config
        agent = self.env.agent
        robot = agent.robot
        self.planner = mplib.Planner(
            urdf=agent.urdf_path,
            srdf=agent.urdf_path.replace(".urdf", ".srdf"),
            user_link_names=[link.get_name() for link in robot.get_links()],
            user_joint_names=[joint.get_name() for joint in robot.get_active_joints()],
            move_group="panda_hand_tcp",
        )
        self.planner.set_base_pose(pose7(actor_matrix(robot)))
        self._base_inverse = self._base_tf_inverse()
        self._vel = np.asarray(self.planner.joint_vel_limits, dtype=float) * config.vel_scale
        self._acc = np.asarray(self.planner.joint_acc_limits, dtype=float) * config.acc_scale
        self.set_speed(1.0)
        self.arm_idx = np.asarray(self.planner.move_group_joint_indices)
        self.limits = np.asarray(self.planner.joint_limits)[self.arm_idx]
        self.rng = np.random.RandomState(0)
        self.obstacles = np.zeros((0, 3))
        self._tree = None
        self.attached = False
        self._base = actor_matrix(robot)  # the robot's base does not move
        self._arm_points: list | None = None  # built on first use (check_arm_links)
        self.log: list[tuple[str, int, float]] = []  #: (method, steps, largest joint change) per planned move
        self.last_method = ""
        self._clik_memo: dict[tuple[bytes, bytes], tuple[np.ndarray, bool]] = {}

    def set_speed(self, scale: float) -> None:
        """Scale the joint velocity and acceleration limits (slower while carrying: less slip)."""
        self.planner.joint_vel_limits = self._vel * scale
        self.planner.joint_acc_limits = self._acc * scale

    # ------------------------------------------------------------------ world
    def current_qpos(self) -> np.ndarray:
        return self.env.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def set_obstacles(self, points: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.obstacles = np.asarray(points, dtype=float).reshape(-1, 3)
        self._tree = cKDTree(self.obstacles) if len(self.obstacles) else None
        if len(self.obstacles):
            self.planner.update_point_cloud(self.obstacles, radius=self.config.point_radius_m)

    def attach(self, hulls: list[trimesh.Trimesh], tcp_to_object: np.ndarray) -> None:
        """Check the grasped object (its convex hulls) against the obstacle points from now on.

        mplib 0.1.1 does not test an attached body against its point cloud (probed: a box or sphere
        attached inside the cloud reports no collision), so the hulls are tested here: an obstacle point
        inside any hull, grown by the point radius, is a collision.
        """
        self._hull_planes = []
        for hull in hulls:
            normals = np.asarray(hull.face_normals, dtype=float)
            offsets = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles_center, dtype=float))
            self._hull_planes.append((normals, offsets))
        all_vertices = np.vstack([h.vertices for h in hulls])
        self._attached_center = all_vertices.mean(axis=0)
        self._attached_radius = float(np.linalg.norm(all_vertices - self._attached_center, axis=1).max())
        self._tcp_to_object = np.asarray(tcp_to_object, dtype=float)
        self.attached = True

    def detach(self) -> None:
        self.attached = False

    def attached_collides(self, arm_q: np.ndarray) -> bool:
        if not self.attached:
            return False
        margin = self.config.point_radius_m
        if self._tree is not None:
            obj = self.fk(arm_q) @ self._tcp_to_object
            center = obj[:3, :3] @ self._attached_center + obj[:3, 3]
            near = self._tree.query_ball_point(center, self._attached_radius + margin)
            if near:
                local = (self.obstacles[near] - obj[:3, 3]) @ obj[:3, :3]
                if any(bool(np.any(np.all(local @ n.T - d <= margin, axis=1))) for n, d in self._hull_planes):
                    return True
        return self.config.check_arm_links and self._object_hits_arm(arm_q)

    def _arm_link_points(self) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
        """(pinocchio link index, surface points in the link's frame, their centre, radius) per arm link."""
        out = []
        for link in self.env.agent.robot.links:
            name = link.get_name()
            meshes = collision_meshes(link) if name in ARM_LINKS else []
            if not meshes:
                continue
            points = surface_points(trimesh.util.concatenate(meshes), np.eye(4), 0.015)
            centre = points.mean(axis=0)
            out.append(
                (
                    self.planner.link_name_2_idx[name],
                    points,
                    centre,
                    float(np.linalg.norm(points - centre, axis=1).max()),
                )
            )
        return out

    def _object_hits_arm(self, arm_q: np.ndarray) -> bool:
        """Whether an arm link's surface point lies inside the attached object's hulls, grown by the margin."""
        if self._arm_points is None:
            self._arm_points = self._arm_link_points()
        model = self.planner.pinocchio_model
        model.compute_forward_kinematics(self.planner.pad_qpos(np.array(arm_q, dtype=float)))
        tcp = self._base @ pose7_matrix(model.get_link_pose(self.planner.move_group_link_id))
        obj = tcp @ self._tcp_to_object
        obj_centre = obj[:3, :3] @ self._attached_center + obj[:3, 3]
        margin = self.config.point_radius_m
        for index, points, centre, radius in self._arm_points:
            link = self._base @ pose7_matrix(model.get_link_pose(index))
            if (
                np.linalg.norm(link[:3, :3] @ centre + link[:3, 3] - obj_centre)
                > radius + self._attached_radius + margin
            ):
                continue
            local = (points @ link[:3, :3].T + link[:3, 3] - obj[:3, 3]) @ obj[:3, :3]
            if any(bool(np.any(np.all(local @ n.T - d <= margin, axis=1))) for n, d in self._hull_planes):
                return True
        return False

    # ------------------------------------------------------------------ kinematics
    def fk(self, qpos: np.ndarray) -> np.ndarray:
        """World pose of the TCP at ``qpos`` (full 9-vector or 7 arm joints)."""
        model = self.planner.pinocchio_model
        model.compute_forward_kinematics(self.planner.pad_qpos(np.array(qpos, dtype=float)))
        return self._base @ pose7_matrix(model.get_link_pose(self.planner.move_group_link_id))

    def _in_collision(self, arm_q: np.ndarray, use_env: bool) -> bool:
        world = self.planner.planning_world
        world.set_use_point_cloud(use_env and len(self.obstacles) > 0)
        world.set_use_attach(False)
        world.set_qpos_all(arm_q)
        if world.collide():
            return True
        return use_env and self.attached_collides(arm_q)

    def _path_in_collision(self, arm_qs, use_env: bool) -> bool:
        """Whether any of the configurations ``arm_qs`` collides: the robot and the point cloud (mplib), then
        the held object (``attached_collides_any``), ``COLLISION_BATCH`` configurations at a time in
        coarse-to-fine order along the path. The same answer as ``_in_collision`` on each in turn; the order
        only finds a collision sooner: a blocked joint line (most of a shortcut's tries) is usually blocked
        over a stretch, which the first, evenly spread batch already meets."""
        world = self.planner.planning_world
        world.set_use_point_cloud(use_env and len(self.obstacles) > 0)
        world.set_use_attach(False)
        ordered = [arm_qs[k] for k in coarse_to_fine(len(arm_qs))]
        for first in range(0, len(ordered), COLLISION_BATCH):
            batch = ordered[first: first + COLLISION_BATCH]
            for arm_q in batch:
                world.set_qpos_all(arm_q)
                if world.collide():
                    return True
            if use_env and self.attached_collides_any(batch):
                return True
        return False

    def attached_collides_any(self, arm_qs) -> bool:
        """Whether the held object collides at any of ``arm_qs`` (a planner may batch the test)."""
        return any(self.attached_collides(q) for q in arm_qs)

    def _base_tf_inverse(self) -> np.ndarray:
        """The inverse of the robot base's 4x4, built as ``mplib.Planner.transform_goal_to_wrt_base``
        builds it (the base does not move, so once instead of once per IK target)."""
        from transforms3d.quaternions import quat2mat

        base_pose = self.planner.robot.get_base_pose()
        base_tf = np.eye(4)
        base_tf[0:3, 3] = base_pose[:3]
        base_tf[0:3, 0:3] = quat2mat(base_pose[3:])
        return np.linalg.inv(base_tf)

    def _goal_wrt_base(self, target7: np.ndarray) -> np.ndarray:
        """``mplib.Planner.transform_goal_to_wrt_base`` with the base's inverse computed once: the same
        operations on the same values."""
        from transforms3d.quaternions import mat2quat, quat2mat

        goal_tf = np.eye(4)
        goal_tf[0:3, 3] = target7[:3]
        goal_tf[0:3, 0:3] = quat2mat(target7[3:])
        goal_tf = self._base_inverse.dot(goal_tf)
        out = np.zeros(7)
        out[:3] = goal_tf[0:3, 3]
        out[3:] = mat2quat(goal_tf[0:3, 0:3])
        return out

    def ik(self, target: np.ndarray, seed_qpos: np.ndarray, use_env: bool = True,
           target7: np.ndarray | None = None) -> np.ndarray | None:
        """A collision-free IK solution near ``seed_qpos`` (then near seeded random starts), or None.
        ``target7``: ``pose7(target)`` when the caller has it (``pose7s`` of a whole path)."""
        target7 = pose7(target) if target7 is None else target7
        goal = self._goal_wrt_base(target7)
        start = self.planner.pad_qpos(np.array(seed_qpos, dtype=float))
        best: tuple[float, np.ndarray] | None = None
        for q0 in self._ik_starts(start, target7):
            q, ok = self._clik(goal, q0)
            arm = q[self.arm_idx]
            if not ok or np.any(arm < self.limits[:, 0] - 1e-4) or np.any(arm > self.limits[:, 1] + 1e-4):
                continue
            if self._in_collision(arm, use_env):
                continue
            cost = float(np.abs(arm - start[self.arm_idx]).max())
            if best is None or cost < best[0]:
                best = (cost, q)
            if q0 is start:
                break
        return None if best is None else best[1]

    def _clik(self, goal: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, bool]:
        """Pinocchio's closed-loop IK from ``q0`` to ``goal`` (wrt the base): (full qpos, converged).

        A pure function of its inputs, remembered (the last ``CLIK_MEMO_SIZE``), because planning asks it the
        same questions again: ``feasible_chain`` tries each of its seeds with the same seeded restarts (an
        unreachable grasp waypoint cost 7 x 25 CLIK runs, 0.1-0.2 s an attempt on the mug tasks), and a
        regrasp or another Cartesian method re-solves the same poses from the same configurations."""
        key = (goal.tobytes(), q0.tobytes())
        answer = self._clik_memo.get(key)
        if answer is None:
            q, ok, _ = self.planner.pinocchio_model.compute_IK_CLIK(self.planner.move_group_link_id, goal, q0)
            answer = (np.asarray(q, dtype=float), bool(ok))
            if len(self._clik_memo) >= CLIK_MEMO_SIZE:
                del self._clik_memo[next(iter(self._clik_memo))]  # the oldest question
            self._clik_memo[key] = answer
        return answer[0].copy(), answer[1]

    def _ik_starts(self, start: np.ndarray, target7: np.ndarray):
        """``start``, then ``config.ik_attempts`` random restarts drawn from a generator seeded by the target
        (the same question gets the same answer), made only when asked for: most IK converges from ``start``."""
        yield start
        rng = np.random.RandomState(int(abs(hash(tuple(np.round(target7, 3)))) % (2**31)))
        for _ in range(self.config.ik_attempts):
            yield self._random_start(start, rng)

    def _random_start(self, start: np.ndarray, rng: np.random.RandomState) -> np.ndarray:
        q = start.copy()
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        q[self.arm_idx] = lo + rng.uniform(size=len(lo)) * (hi - lo)
        return q

    # ------------------------------------------------------------------ planning
    def _timed(self, arm_path: np.ndarray) -> np.ndarray:
        if len(arm_path) < 2 or np.abs(arm_path[-1] - arm_path[0]).max() < 1e-5:
            return np.asarray(arm_path[-1:], dtype=float)
        keep = [0] + [i for i in range(1, len(arm_path)) if np.abs(arm_path[i] - arm_path[i - 1]).max() > 1e-6]
        arm_path = arm_path[keep]
        if len(arm_path) < 2:
            return arm_path
        _, positions, *_ = self.planner.TOPP(arm_path, self.env.control_timestep)
        return np.vstack([positions, arm_path[-1:]])

    def screw(self, target: np.ndarray, qpos: np.ndarray, use_env: bool = True) -> np.ndarray | None:
        result = self.planner.plan_screw(
            pose7(target),
            np.array(qpos, dtype=float),
            qpos_step=0.05,
            time_step=self.env.control_timestep,
            use_point_cloud=use_env and len(self.obstacles) > 0,
            use_attach=False,
        )
        path = self._planned_path(result, use_env)
        if path is None:
            return None
        reached = self.fk(path[-1])
        if np.linalg.norm(reached[:3, 3] - target[:3, 3]) > 0.005:
            return None
        return path

    def joint_line(self, goal_q: np.ndarray, qpos: np.ndarray, use_env: bool = True) -> np.ndarray | None:
        a = np.asarray(qpos, dtype=float)[self.arm_idx]
        b = np.asarray(goal_q, dtype=float)[self.arm_idx]
        steps = max(2, int(np.ceil(np.abs(b - a).max() / self.config.joint_step_rad)) + 1)
        line = np.linspace(a, b, steps)
        if self._path_in_collision(line[1:], use_env):
            return None
        return self._timed(line)

    def through(self, waypoints: list[np.ndarray], qpos: np.ndarray, use_env: bool = True) -> np.ndarray:
        """One timed joint path from ``qpos`` through IK ``waypoints`` (full or arm qpos), without stops.

        For a Cartesian skill already solved as a chain of nearby IK solutions: following the chain keeps
        one IK branch, where planning each pose on its own may jump to another mid-skill (a wrist swinging
        round with the object in hand). Each leg is a joint line, checked for collisions.
        """
        legs = [np.asarray(qpos, dtype=float)[self.arm_idx]]
        legs += [np.asarray(q, dtype=float)[self.arm_idx] if len(q) > len(self.arm_idx) else q for q in waypoints]
        dense = [legs[0]]
        for a, b in itertools.pairwise(legs):
            n = max(1, int(np.ceil(np.abs(b - a).max() / self.config.joint_step_rad)))
            for k in range(1, n + 1):
                q = a + (b - a) * k / n
                if self._in_collision(q, use_env):
                    raise PlanningError(
                        f"the skill's joint path collides near TCP at {np.round(self.fk(q)[:3, 3], 3).tolist()}"
                    )
                dense.append(q)
        path = self._timed(np.array(dense))
        self.last_method = "chain"
        self.log.append(("chain", len(path), float(np.abs(path[-1] - legs[0]).max())))
        return path

    def seeded_rrt(self, goal_q: np.ndarray, qpos: np.ndarray, use_env: bool = True) -> np.ndarray | None:
        """RRT-Connect in joint space with this planner's seeded generator and mplib's collision checks.

        Deterministic for a given seed, unlike OMPL's (whose seed mplib does not expose); then shortcut.
        """
        a = np.asarray(qpos, dtype=float)[self.arm_idx]
        b = np.asarray(goal_q, dtype=float)[self.arm_idx]
        step = 0.15
        lo, hi = self.limits[:, 0], self.limits[:, 1]

        def free(q0: np.ndarray, q1: np.ndarray) -> bool:
            n = max(1, int(np.ceil(np.abs(q1 - q0).max() / self.config.joint_step_rad)))
            return not self._path_in_collision([q0 + (q1 - q0) * k / n for k in range(1, n + 1)], use_env)

        trees = [([a], [-1]), ([b], [-1])]
        for it in range(self.config.rrt_iterations):
            sample = lo + self.rng.uniform(size=len(lo)) * (hi - lo) if it % 5 else (b if it % 2 == 0 else a)
            grow, other = trees[it % 2], trees[(it + 1) % 2]
            near = int(np.argmin([np.abs(n - sample).max() for n in grow[0]]))
            direction = sample - grow[0][near]
            dist = np.abs(direction).max()
            new = sample if dist <= step else grow[0][near] + direction * (step / dist)
            if not free(grow[0][near], new):
                continue
            grow[0].append(new)
            grow[1].append(near)
            # connect the other tree toward the new node greedily
            j = int(np.argmin([np.abs(n - new).max() for n in other[0]]))
            while True:
                d = new - other[0][j]
                dist = np.abs(d).max()
                nxt = new if dist <= step else other[0][j] + d * (step / dist)
                if not free(other[0][j], nxt):
                    break
                other[0].append(nxt)
                other[1].append(j)
                j = len(other[0]) - 1
                if dist <= step:
                    first, second = (grow, other) if it % 2 == 0 else (other, grow)
                    i_first = len(first[0]) - 1 if first is grow else j
                    i_second = j if second is other else len(second[0]) - 1
                    path = self._tree_path(first, i_first)[::-1] + self._tree_path(second, i_second)[1:]
                    return self._timed(self._shortcut(np.array(path), free))
        return None

    @staticmethod
    def _tree_path(tree, i: int) -> list[np.ndarray]:
        nodes, parents = tree
        out = []
        while i != -1:
            out.append(nodes[i])
            i = parents[i]
        return out

    def _shortcut(self, path: np.ndarray, free, rounds: int = 60) -> np.ndarray:
        path = list(path)
        for _ in range(rounds):
            if len(path) <= 2:
                break
            i, j = sorted(self.rng.choice(len(path), 2, replace=False))
            if j - i > 1 and free(path[i], path[j]):
                path = path[: i + 1] + path[j:]
        dense = [path[0]]
        for q0, q1 in itertools.pairwise(path):
            n = max(1, int(np.ceil(np.abs(q1 - q0).max() / 0.05)))
            dense += [q0 + (q1 - q0) * k / n for k in range(1, n + 1)]
        return np.array(dense)

    def rrt(self, goal_q: np.ndarray, qpos: np.ndarray, use_env: bool = True) -> np.ndarray | None:
        result = self.planner.plan_qpos_to_qpos(
            [np.asarray(goal_q, dtype=float)],
            np.array(qpos, dtype=float),
            time_step=self.env.control_timestep,
            planning_time=self.config.rrt_time_s,
            use_point_cloud=use_env and len(self.obstacles) > 0,
            use_attach=False,
        )
        return self._planned_path(result, use_env)

    def _planned_path(self, result: dict, use_env: bool) -> np.ndarray | None:
        """An mplib plan's joint path, or None when it failed or sweeps the carried object into the scene
        (mplib's own attach check is off: it misses the object's hulls against the arm's links)."""
        if result["status"] != "Success":
            return None
        path = np.asarray(result["position"], dtype=float)
        checked = path[::2]
        if use_env and self.attached and self.attached_collides_any(checked[coarse_to_fine(len(checked))]):
            return None
        return path

    def plan(
        self,
        target: np.ndarray,
        qpos: np.ndarray | None = None,
        use_env: bool = True,
        methods: tuple[str, ...] = ("screw", "line", "rrt"),
    ) -> np.ndarray:
        """Arm joint path (N, 7) at the control rate from ``qpos`` to the TCP pose ``target``."""
        qpos = self.current_qpos() if qpos is None else np.asarray(qpos, dtype=float)
        path = self._plan(target, qpos, use_env, methods)
        self.log.append((self.last_method, len(path), float(np.abs(path[-1] - qpos[self.arm_idx]).max())))
        return path

    def _plan(self, target: np.ndarray, qpos: np.ndarray, use_env: bool, methods: tuple[str, ...]) -> np.ndarray:
        self.last_method = "screw"
        if "screw" in methods:
            path = self.screw(target, qpos, use_env)
            if path is not None:
                return path
        goal_q = None
        if "line" in methods or "rrt" in methods:
            goal_q = self.ik(target, qpos, use_env)
            if goal_q is None:
                raise PlanningError(f"no collision-free IK for TCP at {np.round(target[:3, 3], 3).tolist()}")
        self.last_method = "line"
        if "line" in methods:
            path = self.joint_line(goal_q, qpos, use_env)
            if path is not None:
                return path
        self.last_method = "seeded_rrt"
        if "rrt" in methods:
            path = self.seeded_rrt(goal_q, qpos, use_env)
            if path is not None:
                return path
        self.last_method = "rrt"
        if "rrt" in methods:
            path = self.rrt(goal_q, qpos, use_env)
            if path is not None:
                return path
        raise PlanningError(
            f"no collision-free path ({'/'.join(methods)}) to TCP at {np.round(target[:3, 3], 3).tolist()}"
        )


@dataclass
class StepRecord:
    """What ``Runner`` reports after each control step."""

    step: int
    action: np.ndarray
    info: dict


class Runner:
    """Steps the environment along planned paths; ``on_step(env, action)`` sees every step (the recorder)."""

    def __init__(self, env, on_step: Callable[[object, np.ndarray], None] | None = None, max_steps: int = 1500) -> None:
        self.env = env
        self.on_step = on_step
        self.gripper = GRIPPER_OPEN
        self.steps = 0
        self.max_steps = max_steps
        self.last_target = env.unwrapped.agent.robot.get_qpos()[0, :7].cpu().numpy()

    def _step(self, arm_q: np.ndarray) -> None:
        if self.steps >= self.max_steps:
            raise PlanningError(f"episode exceeded {self.max_steps} control steps")
        action = np.concatenate([np.asarray(arm_q, dtype=np.float32)[:7], [np.float32(self.gripper)]])
        if self.on_step is not None:
            self.on_step(self.env, action)
        self.env.step(action)
        self.last_target = np.asarray(arm_q)[:7]
        self.steps += 1

    def follow(self, path: np.ndarray, settle_steps: int = 2) -> None:
        for q in path:
            self._step(q)
        for _ in range(settle_steps):
            self._step(path[-1])

    def hold(self, steps: int) -> None:
        for _ in range(steps):
            self._step(self.last_target)

    def set_gripper(self, value: float, steps: int = 8) -> None:
        self.gripper = value
        self.hold(steps)
