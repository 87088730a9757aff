"""What every scripted expert shares: grasp frames from keypoints, pick, carry, release, and the episode loop.

An expert stands in for the human teleoperator of the paper's source demonstration. It reads only the
mesh's keypoints (and the mesh, for the thickness of what it grasps) and the scene's goal geometry,
and acts in the paper's three stages: the grasp stage (approach the affording point, close), the
transition (collision-free motion, planned), and the skill stage (move the function point relative to
the goal). Its own record of where the stages start is a hint for the annotations; the grasp time of
a recorded demonstration is detected from the gripper state (``demos.detect_grasp_step``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from affordgen_ops.experts.planning import (
    EXPERT_PLANNING,
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    ArmPlanner,
    PlanningConfig,
    PlanningError,
    Runner,
    actor_points,
    table_points,
)
from affordgen_ops.sim.scene import AffordGenEnv
from affordgen_ops.sim.success import Verdict


@dataclass
class ExpertResult:
    """The outcome of one expert episode."""

    success: bool
    verdict: Verdict | None
    steps: int
    failure: str = ""  #: why the expert gave up ("" when it finished its script)
    skill_start: int | None = None  #: the expert's own markers of its skill segment (control steps)
    skill_end: int | None = None
    segments: list[tuple[int, int, int]] = field(default_factory=list)  #: (object, skill start, end) per object
    wall_s: float = 0.0
    checks: dict[str, bool] = field(default_factory=dict)


def grasp_frame(approach: np.ndarray, closing: np.ndarray, center: np.ndarray) -> np.ndarray:
    """TCP pose (4x4) with z along ``approach`` and y along ``closing`` (orthogonalised), at ``center``."""
    z = np.asarray(approach, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(closing, dtype=float)
    y = y - np.dot(y, z) * z
    y = y / np.linalg.norm(y)
    out = np.eye(4)
    out[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    out[:3, 3] = center
    return out


def flip_closing(frame: np.ndarray) -> np.ndarray:
    """The same grasp with the fingers swapped (rotated 180 degrees about the approach axis)."""
    out = frame.copy()
    out[:3, 0] *= -1
    out[:3, 1] *= -1
    return out


def translate(frame: np.ndarray, offset: np.ndarray) -> np.ndarray:
    out = frame.copy()
    out[:3, 3] = out[:3, 3] + np.asarray(offset, dtype=float)
    return out


def along_approach(frame: np.ndarray, distance: float) -> np.ndarray:
    """``frame`` moved by ``distance`` along its own approach axis (negative: backed off)."""
    return translate(frame, frame[:3, 2] * distance)


def chord_center(
    mesh: trimesh.Trimesh, point: np.ndarray, direction: np.ndarray, max_depth: float = 0.05
) -> np.ndarray | None:
    """Middle of the first solid stretch a ray from just outside ``point`` meets along ``direction``.

    Used to find the centre of a handle's bar from its outermost keypoint: the bar's thickness is not
    a keypoint, the mesh knows it.
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    origin = np.asarray(point, dtype=float) - d * 0.02
    hits, _, _ = mesh.ray.intersects_location([origin], [d], multiple_hits=True)
    if len(hits) < 2:
        return None
    t = np.sort((hits - origin) @ d)
    t = t[t > 1e-6]
    if len(t) < 2 or t[0] > 0.02 + max_depth:
        return None
    return origin + d * (t[0] + t[1]) / 2


def yaw_of(direction: np.ndarray) -> float:
    return float(np.arctan2(direction[1], direction[0]))


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    axis = np.asarray(axis, dtype=float)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


class Expert:
    """Base of the per-task experts: subclasses implement ``script``."""

    #: How far before the grasp pose the approach starts, along the approach axis (metres).
    PREGRASP_M = 0.07
    LIFT_M = 0.10
    CLOSE_STEPS = 10
    CARRY_SPEED = 0.6  #: fraction of the planner's joint speed while holding an object
    JOINT_MARGIN = 0.15  #: radians from every joint limit that make a grasp's IK chain comfortable

    def __init__(
        self,
        env,
        config: PlanningConfig = EXPERT_PLANNING,
        on_step: Callable[[object, np.ndarray], None] | None = None,
        max_steps: int = 1500,
    ) -> None:
        self.env = env
        self.u: AffordGenEnv = env.unwrapped
        self.asset = self.u.object_asset
        self.spec = self.u.task_spec
        self.planner = ArmPlanner(env, config)
        self.runner = Runner(env, on_step, max_steps=max_steps)
        self.mesh = self.asset.load_mesh()
        self.hulls = self._hulls()
        self.holding: int | None = None  #: index of the object in hand
        self.skill_start: int | None = None
        self.skill_end: int | None = None
        self.segments: list[tuple[int, int, int]] = []
        self._open_segment: tuple[int, int] | None = None

    def _hulls(self) -> list[trimesh.Trimesh]:
        from affordgen_ops.sim.convex import convex_parts

        return convex_parts(self.asset.mesh_path, self.asset.decomposition)[1]

    # ------------------------------------------------------------------ scene for the planner
    def static_points(self, exclude: tuple[int, ...] = ()) -> np.ndarray:
        """Table, goal object and every object not in ``exclude`` as collision points."""
        parts = [table_points(), actor_points(self.u.goal)]
        for i, obj in enumerate(self.u.objects):
            if i not in exclude:
                parts.append(actor_points(obj))
        return np.vstack(parts)

    def move(
        self,
        target: np.ndarray,
        use_env: bool = True,
        methods: tuple[str, ...] = ("screw", "line", "rrt"),
        settle: int = 2,
        check_hold: bool = True,
    ) -> None:
        path = self.planner.plan(target, use_env=use_env, methods=methods)
        self.runner.follow(path, settle_steps=settle)
        if check_hold:
            self._check_hold(self.planner.last_method)

    def move_to_qpos(self, goal_q: np.ndarray, use_env: bool = True) -> None:
        """A collision-aware joint-space move to configuration ``goal_q`` (a joint line, else RRT-Connect)."""
        here = self.planner.current_qpos()
        for method in (self.planner.joint_line, self.planner.seeded_rrt, self.planner.rrt):
            path = method(goal_q, here, use_env)
            if path is not None:
                self.planner.last_method = method.__name__
                self.runner.follow(path, settle_steps=2)
                self._check_hold(method.__name__)
                return
        raise PlanningError("no collision-free joint path to the planned configuration")

    def _check_hold(self, what: str) -> None:
        if self.holding is not None and not self.u.is_grasping(self.holding):
            raise PlanningError(f"the object slipped out of the gripper during a {what} motion")

    def transit(self, target: np.ndarray, clearance: float = 0.08) -> None:
        """A collision-aware move between distant poses, preferring deterministic motions.

        Direct screw; else up, across and down by screws (above everything in the way); else a joint
        line to the nearest IK solution; RRTConnect only as the last resort.
        """
        try:
            self.move(target, methods=("screw",))
            return
        except PlanningError:
            pass
        here = self.u.tcp_matrix()
        height = max(here[2, 3], target[2, 3]) + clearance
        up = translate(here, [0.0, 0.0, height - here[2, 3]])
        above = translate(target, [0.0, 0.0, height - target[2, 3]])
        try:
            paths = []
            q = self.planner.current_qpos()
            for waypoint in (up, above, target):
                path = self.planner.plan(waypoint, qpos=q, methods=("screw",))
                paths.append(path)
                q = self.planner.planner.pad_qpos(np.array(path[-1], dtype=float))
            for path in paths:
                self.runner.follow(path, settle_steps=0)
            self.runner.hold(2)
            self._check_hold("via-screw")
            return
        except PlanningError:
            pass
        self.move(target, methods=("line", "rrt"))

    def grasp_candidates(self) -> list[np.ndarray]:
        """Object-frame TCP poses that grasp the affording point (task-specific)."""
        raise NotImplementedError

    def skill_check(self, in_hand: np.ndarray, q_lift: np.ndarray) -> list[np.ndarray] | None:
        """IK solutions along the skill for an object held as ``in_hand``, or None if it cannot be done."""
        return []

    def choose_grasp(self, i: int = 0) -> np.ndarray:
        """The grasp (world TCP pose) from which the whole script is reachable.

        Each candidate is followed through IK the way the motions will go -- pregrasp, grasp, lift, the
        skill's poses, each seeded by the previous solution -- because which of the two finger orders
        works is often decided only at the skill's end (a wrist joint at its limit). Candidates come in
        order of preference (the steadiest grasp first); the first whose IK chain keeps every joint
        ``JOINT_MARGIN`` from its limits wins, else the feasible one with the most margin.
        """
        obj = self.u.object_matrix(i)
        with_object, without = self.static_points(), self.static_points(exclude=(i,))
        qpos = self.planner.current_qpos()
        lo, hi = self.planner.limits[:, 0], self.planner.limits[:, 1]
        best: tuple[float, np.ndarray] | None = None
        for local in self.grasp_candidates():
            world = obj @ local
            self.planner.set_obstacles(with_object)
            q_pre = self.planner.ik(along_approach(world, -self.PREGRASP_M), qpos)
            if q_pre is None:
                continue
            self.planner.set_obstacles(without)
            q_grasp = self.planner.ik(world, q_pre)
            lift = translate(world, [0, 0, self.LIFT_M])
            q_lift = None if q_grasp is None else self.planner.ik(lift, q_grasp, use_env=False)
            if q_lift is None:
                continue
            skill = self.skill_check(np.linalg.inv(local), q_lift)
            if skill is None:
                continue
            chain = np.array([q[self.planner.arm_idx] for q in [q_pre, q_grasp, q_lift, *skill]])
            margin = float(np.min(np.minimum(chain - lo, hi - chain)))
            if margin >= self.JOINT_MARGIN:
                best = (margin, world)
                break
            if best is None or margin > best[0]:
                best = (margin, world)
        self.planner.set_obstacles(with_object)
        if best is None:
            raise PlanningError("no grasp of the affording point from which the skill is reachable")
        return best[1]

    def tcp_to_object(self, i: int = 0) -> np.ndarray:
        return np.linalg.inv(self.u.tcp_matrix()) @ self.u.object_matrix(i)

    # ------------------------------------------------------------------ stages
    def pick(self, grasp: np.ndarray, i: int = 0, lift: float | None = None) -> np.ndarray:
        """Approach, close on object ``i`` at TCP pose ``grasp``, lift; return the in-hand transform."""
        self.planner.set_obstacles(self.static_points())
        self.transit(along_approach(grasp, -self.PREGRASP_M))
        self.planner.set_obstacles(self.static_points(exclude=(i,)))
        self.move(grasp, methods=("screw", "line"), settle=3)
        self.runner.set_gripper(GRIPPER_CLOSED, self.CLOSE_STEPS)
        if not self.u.is_grasping(i):
            raise PlanningError("the gripper closed but does not hold the object")
        in_hand = self.tcp_to_object(i)
        self.planner.attach(self.hulls, in_hand)
        self.holding = i
        self.planner.set_speed(self.CARRY_SPEED)
        up = translate(self.u.tcp_matrix(), [0.0, 0.0, self.LIFT_M if lift is None else lift])
        self.move(up, use_env=False, methods=("screw", "line"))
        return in_hand

    def release(self, retreat: float = 0.08, steps: int = 10) -> None:
        """Open the gripper, forget the attached object and back off along the approach axis."""
        self.runner.set_gripper(GRIPPER_OPEN, steps)
        self.holding = None
        self.planner.set_speed(1.0)
        self.planner.detach()
        back = along_approach(self.u.tcp_matrix(), -retreat)
        with contextlib.suppress(PlanningError):  # placed; a failed retreat does not undo it
            self.move(back, use_env=False, methods=("screw", "line"))

    def mark_skill_start(self, i: int = 0) -> None:
        """The annotator's mark: object ``i``'s skill segment starts at the next control step."""
        self._open_segment = (i, self.runner.steps)
        if self.skill_start is None:
            self.skill_start = self.runner.steps

    def mark_skill_end(self) -> None:
        self.skill_end = self.runner.steps
        if self._open_segment is not None:
            i, start = self._open_segment
            self.segments.append((i, start, self.runner.steps))
            self._open_segment = None

    def script(self) -> None:
        raise NotImplementedError

    def run(self) -> ExpertResult:
        """Play the script; the verdict is the environment's success at the end."""
        start = time.perf_counter()
        failure = ""
        try:
            self.script()
        except PlanningError as exc:
            failure = str(exc)
        verdict = self.u.evaluate_state()
        return ExpertResult(
            success=verdict.success and not failure,
            verdict=verdict,
            steps=self.runner.steps,
            failure=failure or ("" if verdict.success else "unmet: " + ", ".join(verdict.failed())),
            skill_start=self.skill_start,
            skill_end=self.skill_end,
            segments=list(self.segments),
            wall_s=time.perf_counter() - start,
            checks=dict(verdict.checks),
        )
