"""One generated trajectory, planned: replayed grasp and skill segments, planned transitions, joint targets.

For a new mesh (its affording and function points) at a new pose ``T'``:

1. the grasp segment's end-effector poses follow ``replay.transfer_grasp_segment`` and the skill
   segment's ``replay.transfer_skill_segment`` (function point relative to the goal object);
2. every waypoint of both gets a joint solution by inverse kinematics, each seeded by the previous one,
   so the arm moves continuously; a waypoint without a solution, or a solution that jumps, is an IK
   failure. The segments keep the source's timing, slowed down uniformly where the new joint path
   would exceed the Panda's velocity or acceleration limits;
3. each replayed segment's first configuration is chosen so that the whole segment can be followed
   (the IK solution nearest the arm first, other branches when that one runs into a joint limit), and
   the transitions to it (from the robot's start to the pre-grasp; from the grasp, lifted, to the
   skill's first configuration, with the object in hand) are planned by ``experts.planning.ArmPlanner`` over mplib: the
   table and the goal object (and, before the grasp, the object) are obstacles, the grasped object's
   convex hulls are attached to the hand. In order: a screw motion (mplib's Cartesian interpolation,
   collision-checked all along); a spherical-linear interpolation of the end-effector pose solved by IK
   waypoint by waypoint, used only when every waypoint is checked free; each of those up, across and
   down; a straight line in joint space; a seeded RRT-Connect. Planned paths are time
   parameterised by TOPP-RA (toppra, through mplib) under the planner's joint velocity and acceleration
   limits -- the expert's (``PlanningConfig``: 0.55 rad/s and 0.55 rad/s^2, 0.6 of that while carrying),
   well inside the Panda's own (``PANDA_VELOCITY_LIMITS``, ``PANDA_ACCELERATION_LIMITS``), which the
   replayed segments are held to (``PlanConfig.limit_fraction`` of them).

Nothing here steps the simulator: the plan is a function of the source, the mesh, its points, the pose
and the seed. ``simcheck`` then runs it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np
import trimesh

from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.success import pour_direction
from affordgen_ops.trajectories.replay import (
    carry_tilt_on,
    ee_to_function_point,
    invert,
    transfer_grasp_segment,
    transfer_skill_segment,
)
from affordgen_ops.trajectories.source import SourceTrajectory

#: Failure reasons a generated trajectory can be kept apart with (``simcheck`` adds "task").
IK, PLANNING, TASK = "ik", "planning", "task"
FAILURE_REASONS = (IK, PLANNING, TASK)

SEGMENTS = ("transition_0", "grasp", "transition_1", "skill")
#: Two arm configurations closer than this in every joint (rad) are taken for one IK branch.
BRANCH_TOLERANCE_RAD = 1e-2

#: The Franka Panda's joint velocity (rad/s) and acceleration (rad/s^2) limits (Franka's datasheet).
PANDA_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


class PlanError(AffordGenError):
    """No executable trajectory for this mesh at this pose; ``reason`` is ``ik`` or ``planning``."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


#: What mplib and TOPP-RA raise when their numerics break down on one configuration (a singular Jacobian,
#: a path TOPP-RA cannot parameterise: ``toppra`` returns None, unpacking it is a TypeError).
NUMERICAL_ERRORS = (ArithmeticError, ValueError, RuntimeError, TypeError)


@contextmanager
def numerical_failure_is(reason: str, what: str):
    """Inside, a numerical exception of the planner's libraries fails this attempt (a ``PlanError`` with
    ``reason``, recorded like any other failure) instead of the whole mesh's generation."""
    try:
        yield
    except PlanError:
        raise
    except NUMERICAL_ERRORS as exc:
        message = " ".join(str(exc).split())[:200]
        raise PlanError(reason, f"{what} failed numerically ({type(exc).__name__}: {message})") from exc


@dataclass(frozen=True)
class PlanConfig:
    """Knobs of the trajectory planning; the defaults are what the benchmark was run with."""

    lift_m: float = 0.08  #: straight up after the grasp, before the transition proper
    transition_settle_steps: int = 3  #: steps holding a transition's end, so the next stage starts at rest
    settle_steps: int = 40  #: steps holding the skill's last targets (a released object comes to rest)
    max_extra_settle_steps: int = 100  #: more holding, in the simulator, while the object still moves
    rest_speed_m_s: float = 0.01  #: ... faster than this
    rest_angular_speed_rad_s: float = 0.2  #: ... or turning faster than this
    #: judge "still moves" by the object's recorded path over the last ``REST_WINDOW_STEPS`` (its mean speed)
    #: instead of the solver's velocity at one instant: a knife pressed on the food or a teapot held at its
    #: pour keeps a constant 0.03 m/s, 1.5 rad/s velocity in PhysX while its pose does not change, and was
    #: held for all ``max_extra_settle_steps`` (5 s) of every attempt; False: the earlier instantaneous check
    rest_from_path: bool = True
    closed_loop: bool = True  #: re-plan from the grip measured in the simulator (``simcheck``)
    regrasp_tolerance_m: float = 0.002  #: re-plan the skill when the measured grip moves its function point more
    track_lead: bool = True  #: command targets ahead by the joint drives' lag (``EpisodePlan.actions``)
    via_clearance_m: float = 0.08  #: the up-across-down transition rises this far above both ends
    carry_speed: float = 0.6  #: fraction of the planner's joint speed while holding the object
    max_joint_step_rad: float = 0.3  #: an IK solution further than this from the previous one is a jump
    #: a segment that needs slowing more than this is an IK failure. 6, not 4: a grasp replayed past a wrist
    #: singularity needed 4.1x (``mug_generated_1000``, issue 17) and is harmless slowed down
    max_slowdown: float = 6.0
    limit_fraction: float = 0.5  #: replayed segments stay under this fraction of the Panda's joint limits
    slerp_waypoints_per_m: float = 60.0  #: density of the last-resort interpolation
    ik_branches: int = 6  #: seeded random IK restarts tried when the nearest solution cannot follow a segment
    turn_step_deg: float = 15.0  #: turns tried about a rotationally symmetric goal (a cup)
    max_turns: int = 6  #: at most this many of the goal's symmetric turns are tried, least hand rotation first
    adapt_grasp: bool = True  #: turn the grasp to the new handle's long direction (``grasp_turn``)
    #: slide an unreachable grasp along the handle's long direction (``EpisodePlanner.reach_sliding``)
    slide_grasp: bool = True
    grasp_slide_step_m: float = 0.005
    max_grasp_slide_m: float = 0.015
    #: where the replayed grasp's run fails, run the same pose again with the grasp slid along the handle
    #: (``regrasp.run_with_regrasp``, ``regrasp.REGRASP_SLIDES_M``); False: one run per pose
    regrasp: bool = True
    arrival_tolerance_rad: float = 0.05  #: a Cartesian transition must end this close to the chosen configuration
    #: a pour's skill tilts on until the vessel is empty (``Episode.pour_tilt_deg``), at most this far: a mug
    #: poured with a teapot's 42-46 degrees lets out 1-3 of its 8 spheres, and 70 empties most mugs of range A
    #: (the tuning range) far enough; a teapot's skill already tilts past what empties it
    max_pour_tilt_deg: float = 70.0
    object_point_spacing_m: float = 0.008


@dataclass
class PlannedSegment:
    name: str
    qpos: np.ndarray  #: (N, 7) arm joint targets, one per control step
    gripper: np.ndarray  #: (N,) gripper command
    method: str = ""  #: how a transition was found; "replay" for the replayed segments
    slowdown: float = 1.0
    turn_deg: float = 0.0  #: for the skill: the goal's symmetric turn it was replayed about


@dataclass
class EpisodePlan:
    segments: list[PlannedSegment]
    object_pose: np.ndarray  #: T', 4x4
    dt: float  #: control period, s
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return sum(len(s.qpos) for s in self.segments)

    def qpos(self) -> np.ndarray:
        """(N, 7) the planned joint path."""
        return np.vstack([s.qpos for s in self.segments])

    def gripper(self) -> np.ndarray:
        return np.concatenate([s.gripper for s in self.segments])

    def actions(self, lead_s: float = 0.0) -> np.ndarray:
        """(N, 8) actions for ``pd_joint_pos``: 7 joint targets and the gripper command.

        ``lead_s`` > 0 commands each target of a *replayed* segment ahead of its path by ``lead_s`` times
        its planned velocity: a PD joint drive with stiffness k and damping d trails a path moving at speed
        v by (d / k) v, so with ``lead_s = d / k`` the arm follows the replayed path instead of lagging
        behind it (by about a centimetre at the hand, enough to miss a mug's handle hole). Transitions are
        left to lag: only their freedom from collision matters, and the lag smooths the accelerations a
        grasped object feels (leading them made a teapot slip out of the fingers).
        """
        parts = []
        for s in self.segments:
            q = s.qpos
            if lead_s > 0 and s.method == "replay" and len(q) > 1:
                q = q + lead_s * np.gradient(q, self.dt, axis=0)
            parts.append(np.hstack([q, s.gripper[:, None]]))
        return np.vstack(parts).astype(np.float32)

    def segment_names(self) -> list[str]:
        return [s.name for s in self.segments for _ in range(len(s.qpos))]

    def segment_ends(self) -> dict[str, int]:
        """Index of each segment's last step in the whole trajectory."""
        out, n = {}, 0
        for s in self.segments:
            n += len(s.qpos)
            out[s.name] = n - 1
        return out


def fast_fk(planner) -> Callable[[np.ndarray], np.ndarray]:
    """``arm_qpos -> 4x4`` world TCP pose, as ``ArmPlanner.fk`` but with the robot's base pose read once
    (the base never moves; reading it from the simulator is most of ``fk``'s time)."""
    from affordgen_ops.experts.planning import pose7_matrix
    from affordgen_ops.sim.scene import actor_matrix

    base = actor_matrix(planner.env.agent.robot)
    model = planner.planner.pinocchio_model
    link = planner.planner.move_group_link_id
    pad = planner.planner.pad_qpos

    def fk(qpos: np.ndarray) -> np.ndarray:
        model.compute_forward_kinematics(pad(np.array(qpos, dtype=float)))
        return base @ pose7_matrix(model.get_link_pose(link))

    return fk


def retime(qpos: np.ndarray, gripper: np.ndarray, dt: float, vel_limit: np.ndarray, acc_limit: np.ndarray,
           max_slowdown: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Slow a joint path down uniformly until it respects the limits; (qpos, gripper, factor).

    Uniform scaling by ``s`` divides velocities by ``s`` and accelerations by ``s**2``; the path and the
    gripper's timing along it are kept.
    """
    if len(qpos) < 3:
        return qpos, gripper, 1.0
    vel = np.diff(qpos, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    factor = max(1.0, float(np.max(np.abs(vel) / vel_limit)), float(np.sqrt(np.max(np.abs(acc) / acc_limit))))
    if factor > max_slowdown:
        raise PlanError(IK, f"the replayed joint path needs {factor:.1f}x slowing to respect the joint limits")
    if factor <= 1.0 + 1e-9:
        return qpos, gripper, 1.0
    n = len(qpos)
    t_new = np.linspace(0.0, n - 1, int(np.ceil((n - 1) * factor)) + 1)
    q_new = np.stack([np.interp(t_new, np.arange(n), qpos[:, j]) for j in range(qpos.shape[1])], axis=1)
    g_new = np.asarray(gripper)[np.clip(np.rint(t_new).astype(int), 0, n - 1)]
    return q_new, g_new, factor


def time_parameterise(arm_path: np.ndarray, planner, dt: float) -> np.ndarray:
    """Joint positions at the control rate along ``arm_path``, time-optimal under the planner's joint
    velocity and acceleration limits (TOPP-RA, through mplib's ``Planner.TOPP``)."""
    keep = [0] + [i for i in range(1, len(arm_path)) if np.abs(arm_path[i] - arm_path[i - 1]).max() > 1e-6]
    arm_path = np.asarray(arm_path, dtype=float)[keep]
    if len(arm_path) < 2:
        return arm_path
    with numerical_failure_is(PLANNING, "TOPP-RA time parameterisation"):
        _, positions, *_ = planner.planner.TOPP(arm_path, dt)
    return np.vstack([positions, arm_path[-1:]])


def slerp_poses(start: np.ndarray, goal: np.ndarray, count: int) -> np.ndarray:
    """``count`` poses from ``start`` to ``goal``: positions on the line, orientations by slerp."""
    from scipy.spatial.transform import Rotation, Slerp

    count = max(2, int(count))
    fractions = np.linspace(0.0, 1.0, count)
    rotations = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], goal[:3, :3]])))(fractions)
    out = np.tile(np.eye(4), (count, 1, 1))
    out[:, :3, :3] = rotations.as_matrix()
    out[:, :3, 3] = start[:3, 3] + fractions[:, None] * (goal[:3, 3] - start[:3, 3])
    return out


class EpisodePlanner:
    """Plans episodes of one task on one mesh (the planner, the static obstacles and the object's shape).

    ``planner`` is an ``experts.planning.ArmPlanner`` for the task's environment; ``static_points`` are the
    table and goal object as collision points; ``hulls`` the object's convex parts (canonical frame).
    """

    def __init__(self, planner, static_points: np.ndarray, hulls: list[trimesh.Trimesh], rest_qpos: np.ndarray,
                 config: PlanConfig | None = None, goal_symmetry: tuple[float, ...] | str = (0.0,)) -> None:
        from affordgen_ops.experts.planning import surface_points

        config = config or PlanConfig()
        self.planner = planner
        self.fk = fast_fk(planner)
        self.static_points = np.asarray(static_points, dtype=float)
        self.hulls = hulls
        self.rest_qpos = np.asarray(rest_qpos, dtype=float)
        self.goal_symmetry = goal_symmetry  #: ``conventions.SYMMETRIES_ABOUT_Z`` of the goal's category
        self.config = config
        merged = trimesh.util.concatenate(hulls)
        self.object_points_local = surface_points(merged, np.eye(4), config.object_point_spacing_m)
        self.dt = float(planner.env.control_timestep)
        self.arm_idx = planner.arm_idx
        self.vel_limit = PANDA_VELOCITY_LIMITS * config.limit_fraction
        self.acc_limit = PANDA_ACCELERATION_LIMITS * config.limit_fraction
        self.rng = np.random.RandomState(0)
        self.timings = {"ik_s": 0.0, "transition_s": 0.0}

    def full_qpos(self, arm: np.ndarray, fingers_from: np.ndarray) -> np.ndarray:
        """The planner's full configuration with ``arm``'s joints, the rest (fingers) from ``fingers_from``."""
        q = np.asarray(fingers_from, dtype=float).copy()
        q[self.arm_idx] = arm
        return q

    def retime(self, qpos: np.ndarray, gripper: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        return retime(qpos, gripper, self.dt, self.vel_limit, self.acc_limit, self.config.max_slowdown)

    def _static(self, ep: Episode) -> np.ndarray:
        """The obstacles of ``ep``'s carry and skill: table, goal and the other objects where they are."""
        return self.static_points if ep.obstacles is None else np.vstack([self.static_points, ep.obstacles])

    def object_points(self, pose: np.ndarray) -> np.ndarray:
        """The object's surface points (``object_points_local``) at the world pose ``pose``."""
        return self.object_points_local @ pose[:3, :3].T + pose[:3, 3]

    def _settled(self, path: np.ndarray) -> np.ndarray:
        """``path`` and a few steps holding its end, so that the arm is at rest where the next stage starts."""
        return np.vstack([path, np.repeat(path[-1:], self.config.transition_settle_steps, axis=0)])

    # ------------------------------------------------------------------ inverse kinematics
    def ik_chain(self, name: str, targets: np.ndarray, seed_q: np.ndarray,
                 optional_from: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Joint solutions (N, 7) of a pose sequence, each seeded by the previous; and the last full qpos.

        Waypoints from ``optional_from`` on may be dropped: a path that cannot follow them ends where it
        could (the retreat after a release: the object is placed, the hand need not back off exactly).
        """
        from affordgen_ops.experts.planning import pose7s

        start = time.perf_counter()
        try:
            q = np.asarray(seed_q, dtype=float)
            out = []
            sevens = pose7s(targets)
            for i, target in enumerate(targets):
                with numerical_failure_is(IK, f"IK of {name} waypoint {i + 1}/{len(targets)}"):
                    solution = self.planner.ik(target, q, use_env=False, target7=sevens[i])
                arm = None if solution is None else np.asarray(solution, dtype=float)[self.arm_idx]
                jump = 0.0 if arm is None or not out else float(np.abs(arm - out[-1]).max())
                if arm is None or jump > self.config.max_joint_step_rad:
                    if optional_from is not None and i >= optional_from and out:
                        break
                    if arm is None:
                        raise PlanError(IK, f"no IK solution for {name} waypoint {i + 1}/{len(targets)} at "
                                            f"{np.round(target[:3, 3], 3).tolist()}")
                    raise PlanError(IK, f"IK solution of {name} waypoint {i + 1}/{len(targets)} jumps by "
                                        f"{jump:.2f} rad")
                out.append(arm)
                q = np.asarray(solution, dtype=float)
            return np.asarray(out), q
        finally:
            self.timings["ik_s"] += time.perf_counter() - start

    def feasible_chain(self, name: str, targets: np.ndarray, near_q: np.ndarray,
                       optional_from: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A continuous joint path through ``targets`` that starts collision-free, preferring the start
        configuration nearest ``near_q``; other IK branches (seeded random restarts) when that one runs
        into a joint limit or a jump part-way. Returns the path (N, 7) and its first full qpos."""
        p = self.planner
        seeds = self._branch_seeds(near_q)
        first_error: PlanError | None = None
        tried: list[np.ndarray] = []
        for seed in seeds:
            start = time.perf_counter()
            q0 = p.ik(targets[0], seed, use_env=True)
            self.timings["ik_s"] += time.perf_counter() - start
            if q0 is None:
                continue
            arm0 = np.asarray(q0, dtype=float)[self.arm_idx]
            if any(np.abs(arm0 - t).max() < BRANCH_TOLERANCE_RAD for t in tried):
                continue
            tried.append(arm0)
            try:
                arms, _ = self.ik_chain(name, targets, q0, optional_from)
                return arms, np.asarray(q0, dtype=float)
            except PlanError as exc:
                first_error = first_error or exc
        if first_error is not None:
            raise first_error
        raise self._unreachable(name, targets)

    def _branch_seeds(self, near_q: np.ndarray, peek: bool = False) -> list[np.ndarray]:
        """``near_q`` and ``config.ik_branches`` random restarts drawn from ``self.rng``; ``peek``: without
        advancing it (the seeds ``feasible_chain`` will draw next)."""
        near_q = np.asarray(near_q, dtype=float)
        lo, hi = self.planner.limits[:, 0], self.planner.limits[:, 1]
        state = self.rng.get_state() if peek else None
        seeds = [near_q] + [self.full_qpos(lo + self.rng.uniform(size=len(lo)) * (hi - lo), near_q)
                            for _ in range(self.config.ik_branches)]
        if state is not None:
            self.rng.set_state(state)
        return seeds

    def _reachable(self, target: np.ndarray, near_q: np.ndarray) -> bool:
        """Whether ``feasible_chain``'s seeds find a collision-free IK solution at ``target``."""
        start = time.perf_counter()
        try:
            return any(self.planner.ik(target, seed, use_env=True) is not None
                       for seed in self._branch_seeds(near_q, peek=True))
        finally:
            self.timings["ik_s"] += time.perf_counter() - start

    @staticmethod
    def _unreachable(name: str, targets: np.ndarray) -> PlanError:
        return PlanError(IK, f"no collision-free IK solution for the first {name} waypoint at "
                             f"{np.round(targets[0][:3, 3], 3).tolist()}")

    # ------------------------------------------------------------------ transitions
    def transition(self, start_q: np.ndarray, goal_q: np.ndarray, carrying: bool,
                   cartesian: bool = True) -> tuple[np.ndarray, str]:
        """A collision-free joint path (N, 7) from ``start_q`` to the configuration ``goal_q``; (path, method).
        ``cartesian`` False skips the Cartesian paths (the caller has tried them already)."""
        start = time.perf_counter()
        try:
            with numerical_failure_is(PLANNING, "mplib transition planning"):
                return self._transition(np.asarray(start_q, dtype=float), np.asarray(goal_q, dtype=float),
                                        carrying, cartesian)
        finally:
            self.timings["transition_s"] += time.perf_counter() - start

    def _arrives(self, path: np.ndarray | None, goal_q: np.ndarray) -> bool:
        tol = self.config.arrival_tolerance_rad
        return path is not None and float(np.abs(path[-1] - goal_q[self.arm_idx]).max()) < tol

    def cartesian_paths(self, start_q: np.ndarray, goal: np.ndarray):
        """Collision-checked Cartesian paths from ``start_q`` to the TCP pose ``goal``, best first. Yields
        (path, method): a screw motion (mplib); a spherical-linear interpolation solved by IK waypoint by
        waypoint (where the screw's Jacobian steps stall at a joint limit); then each of those up, across
        and down. They turn the hand about one axis at a uniform rate, which a grasped object that can
        pivot about the fingers (a teapot held by its handle's bar) rides out far better than the turns
        of a joint-space path."""
        here = self.fk(start_q)
        for method, leg in (("screw", self._screw), ("slerp", self._checked_slerp)):
            path = leg(start_q, here, goal)
            if path is not None:
                yield path, method
        height = max(here[2, 3], goal[2, 3]) + self.config.via_clearance_m
        up = here.copy()
        up[2, 3] = height
        above = goal.copy()
        above[2, 3] = height
        for method, leg in (("via_screw", self._screw), ("via_slerp", self._checked_slerp)):
            legs, q, pose = [], start_q, here
            for waypoint in (up, above, goal):
                path = leg(q, pose, waypoint)
                if path is None:
                    break
                legs.append(path)
                q, pose = self.full_qpos(path[-1], q), waypoint
            else:
                yield np.vstack(legs), method

    def _screw(self, start_q: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        return self.planner.screw(goal, start_q, use_env=True)

    def _transition(self, start_q: np.ndarray, goal_q: np.ndarray, carrying: bool,
                    cartesian: bool) -> tuple[np.ndarray, str]:
        p = self.planner
        goal = self.fk(goal_q)
        for path, method in self.cartesian_paths(start_q, goal) if cartesian else ():
            if self._arrives(path, goal_q):
                return path, method
        path = p.joint_line(goal_q, start_q, use_env=True)
        if path is not None:
            return path, "joint_line"
        path = p.seeded_rrt(goal_q, start_q, use_env=True)
        if path is not None:
            return path, "rrt"
        raise PlanError(PLANNING, f"no collision-free transition to {np.round(goal[:3, 3], 3).tolist()}"
                        + (" with the object in hand" if carrying else ""))

    def transition_into(self, name: str, start_q: np.ndarray, targets: np.ndarray, carrying: bool,
                        cartesian: bool = True, joint_space: bool = True,
                        optional_from: int | None = None) -> tuple[np.ndarray, str, np.ndarray, np.ndarray]:
        """A transition from ``start_q`` into a replayed segment and the segment's joint path.

        A Cartesian path to the segment's first pose is taken when the segment can be followed from where
        it arrives; otherwise (``joint_space``) the segment's start configuration is chosen first
        (``feasible_chain``) and the transition planned to it. ``cartesian`` False skips the Cartesian
        paths: the caller has tried them from ``start_q`` already, and they are deterministic, so they
        would fail again. Returns (transition path, method, segment joint path, segment start qpos).

        An arrival within ``BRANCH_TOLERANCE_RAD`` of one the segment could not be followed from is not
        followed again (``feasible_chain``'s rule for its seeds): it starts the same chain of IK solutions,
        which fails where the first did (a mug's pour tilt, 120 IK solves in: the screw motion and the
        interpolation arrive within it of each other).

        A first pose that ``feasible_chain``'s seeds find no collision-free IK solution for fails at once,
        before the Cartesian paths: a grasp slid along a handle into the table has no way in, and finding
        that out by failing every Cartesian path first cost a tenth of a mug attempt. (Measured on the mug
        tasks, every such pose failed the Cartesian paths too.)
        """
        if cartesian and joint_space and not self._reachable(targets[0], start_q):
            raise self._unreachable(name, targets)  # what the Cartesian paths and ``feasible_chain`` would find
        start = time.perf_counter()
        failed: list[np.ndarray] = []  # where the segment could not be followed from
        try:
            for path, method in self.cartesian_paths(start_q, targets[0]) if cartesian else ():
                if any(np.abs(path[-1] - arm).max() < BRANCH_TOLERANCE_RAD for arm in failed):
                    continue  # the same IK branch as an arrival the segment failed from
                q_end = self.full_qpos(path[-1], start_q)
                try:
                    arms, _ = self.ik_chain(name, targets, q_end, optional_from)
                except PlanError:
                    failed.append(np.asarray(path[-1], dtype=float))
                    continue
                return path, method, arms, q_end
        finally:
            self.timings["transition_s"] += time.perf_counter() - start
        if not joint_space:
            raise PlanError(PLANNING, f"no Cartesian transition into the {name} segment")
        arms, q0 = self.feasible_chain(name, targets, start_q, optional_from)
        path, method = self.transition(start_q, q0, carrying, cartesian=False)
        return path, method, arms, q0

    def _checked_slerp(self, start_q: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """Spherical-linear interpolation of the TCP pose, kept only if every waypoint is reachable and free."""
        from affordgen_ops.experts.planning import pose7s

        p = self.planner
        distance = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        poses = slerp_poses(start, goal, int(np.ceil(distance * self.config.slerp_waypoints_per_m)) + 8)
        q = np.asarray(start_q, dtype=float)
        arms = [q[self.arm_idx]]
        for pose, pose_7 in zip(poses[1:], pose7s(poses[1:]), strict=True):
            solution = p.ik(pose, q, use_env=True, target7=pose_7)
            if solution is None:
                return None
            arm = np.asarray(solution, dtype=float)[self.arm_idx]
            if np.abs(arm - arms[-1]).max() > self.config.max_joint_step_rad:
                return None
            arms.append(arm)
            q = np.asarray(solution, dtype=float)
        try:
            return time_parameterise(np.asarray(arms), self.planner, self.dt)
        except RuntimeError:  # TOPP-RA found no feasible timing (a numerical failure, seen on a handbag):
            return None  # this candidate is not taken, the next way of planning the transition is tried

    def _carrying(self, tcp_to_object: np.ndarray | None):
        """Context for planning with the object's hulls attached at ``tcp_to_object`` (None: nothing held)."""
        import contextlib

        p = self.planner

        @contextlib.contextmanager
        def attached():
            if tcp_to_object is None:
                yield
                return
            p.attach(self.hulls, tcp_to_object)
            p.set_speed(self.config.carry_speed)
            try:
                yield
            finally:
                p.detach()
                p.set_speed(1.0)

        return attached()

    # ------------------------------------------------------------------ the episode, stage by stage
    def grasp_targets(self, ep: Episode) -> np.ndarray:
        """End-effector poses of the grasp segment on the new mesh at its pose (turned by ``ep.grasp_adjust``)."""
        world = transfer_grasp_segment(ep.source.grasp_poses, ep.source.object_init, ep.source.affording_point,
                                       ep.affording_point, ep.object_pose)
        shift = np.eye(4)
        shift[:3, 3] = ep.grasp_shift
        return ep.object_pose @ shift @ ep.grasp_adjust @ invert(ep.object_pose) @ world

    def skill_targets(self, ep: Episode, turn_deg: float = 0.0, ee_in_object: np.ndarray | None = None) -> np.ndarray:
        """End-effector poses of the skill segment on the new mesh, about the goal turned by ``turn_deg``.

        The new mesh's end-effector-to-function-point transform comes from its grip: the grasp segment's
        grasp pose (``ee_in_object`` None) or, once the grip has been measured in the simulator
        (``ee_in_object``: the end effector in the object's frame while it holds it), that measurement.
        """
        if ee_in_object is None:
            grasp = self.grasp_targets(ep)[ep.source.bounds.grasp_step - ep.source.bounds.approach_start]
            ee_in_object = invert(ep.object_pose) @ grasp
        ee_to_fun_new = ee_to_function_point(ee_in_object, ep.function_point)
        reference = ep.goal_pose @ _rot_z(np.radians(turn_deg))
        targets = transfer_skill_segment(ep.source.skill_poses, ep.source.ee_to_fun(), ee_to_fun_new,
                                         ep.source.goal, reference)
        if ep.pour_tilt_deg is None:
            return targets
        return carry_tilt_on(targets, ee_to_fun_new, pour_direction(ep.function_point), ep.pour_tilt_deg)

    def turns(self, ep: Episode, hand: np.ndarray, ee_in_object: np.ndarray | None) -> list[float]:
        """The goal's symmetric turns to try for the skill, those needing the least turn of the hand first.

        A goal that looks the same turned about its vertical axis (a cup: any turn; a food block: a half
        turn) leaves the skill's meaning unchanged when the function point's path is turned with it, so
        the skill is replayed about whichever turn the hand reaches with the least rotation from where it
        holds the object -- as a teleoperator pours from the side the teapot already faces.
        """
        sym = self.goal_symmetry
        if sym == "continuous":
            candidates = list(np.arange(-180.0, 180.0, self.config.turn_step_deg))
        else:
            candidates = [float(a) for a in sym]
        if len(candidates) == 1:
            return candidates
        start = self.skill_targets(ep, 0.0, ee_in_object)[0]
        cost = [_angle(hand, _rot_z(np.radians(a)) @ start) for a in candidates]
        order = [candidates[i] for i in np.argsort(cost, kind="stable")]
        return order[: self.config.max_turns]

    def reach(self, ep: Episode, start_q: np.ndarray | None = None) -> tuple[list[PlannedSegment], np.ndarray]:
        """Transition 0 (the object an obstacle) and the replayed grasp segment; and the last qpos.
        ``start_q``: where the arm starts (None: the rest configuration; a later object: where the previous
        one's skill left it)."""
        p = self.planner
        object_points = self.object_points(ep.object_pose)
        p.detach()
        p.set_speed(1.0)
        p.set_obstacles(np.vstack([self._static(ep), object_points]))
        start = self.rest_qpos if start_q is None else np.asarray(start_q, dtype=float)
        path, method, arms, q0 = self.transition_into("grasp", start, self.grasp_targets(ep), carrying=False)
        path = self._settled(path)
        first = PlannedSegment("transition_0", path, np.full(len(path), ep.source.grasp_gripper[0]), method)
        arms, grip, factor = self.retime(arms, ep.source.grasp_gripper)
        return [first, PlannedSegment("grasp", arms, grip, "replay", factor)], self.full_qpos(arms[-1], q0)

    def reach_sliding(self, ep: Episode,
                      start_q: np.ndarray | None = None) -> tuple[list[PlannedSegment], np.ndarray, Episode]:
        """``reach``, and where the replayed grasp cannot be reached (no IK, or the hand in the table or
        the goal), the same grasp slid along what it holds (``ep.slide_axis``: a handle's bar), nearest
        first, up to ``config.max_grasp_slide_m`` either way. Returns the segments, the last qpos and the
        episode as reached (its ``grasp_shift`` set), which the carry and the skill must then use.

        Why: the affording point fixes *where along* a handle the source grasped, and a new mesh's handle
        can sit lower (a short mug: the hand would go into the table) or the transferred point a few
        millimetres off along it; a person slides the grip along the bar, which changes neither the grip's
        orientation nor, through the measured end-effector-to-function-point transform, the skill.
        """
        try:
            segments, q = self.reach(ep, start_q)
            return segments, q, ep
        except PlanError as first:
            if not np.any(ep.slide_axis) or first.reason != IK:
                raise
            error = first
        step, limit = self.config.grasp_slide_step_m, self.config.max_grasp_slide_m
        for k in range(1, round(limit / step) + 1):
            for sign in (1.0, -1.0):
                slid = replace(ep, grasp_shift=ep.grasp_shift + sign * k * step * np.asarray(ep.slide_axis))
                try:
                    segments, q = self.reach(slid, start_q)
                    return segments, q, slid
                except PlanError:
                    continue
        raise error

    def carry(self, ep: Episode, q: np.ndarray, tcp_to_object: np.ndarray,
              ee_in_object: np.ndarray | None = None) -> tuple[PlannedSegment, np.ndarray, np.ndarray, float]:
        """Transition 1 -- lift, then to the skill's first configuration, the object's hulls attached -- and
        the skill's joint path; returns (transition, skill joint path, qpos at the skill's start, turn)."""
        p = self.planner
        p.set_obstacles(self._static(ep))
        with self._carrying(tcp_to_object):
            lifted = self.fk(q)
            lifted[2, 3] += self.config.lift_m
            lift = p.screw(lifted, q, use_env=True)
            if lift is None:
                goal = p.ik(lifted, q, use_env=True)
                if goal is None:
                    raise PlanError(IK, "no collision-free IK to lift the object")
                lift, _ = self.transition(q, goal, carrying=True)
            q = self.full_qpos(lift[-1], q)
            # every turn by a calm Cartesian path first, then (its Cartesian paths tried) by joint-space planning
            first_error: PlanError | None = None
            turns = self.turns(ep, self.fk(q), ee_in_object)
            for joint_space, turn in [(False, t) for t in turns] + [(True, t) for t in turns]:
                targets = self.skill_targets(ep, turn, ee_in_object)
                try:
                    path, method, arms, q_skill = self.transition_into(
                        "skill", q, targets, carrying=True, cartesian=not joint_space, joint_space=joint_space,
                        optional_from=ep.source.release_index)
                except PlanError as exc:
                    if joint_space:
                        first_error = first_error or exc
                    continue
                break
            else:
                raise first_error or PlanError(IK, "no skill start reachable")
        both = self._settled(np.vstack([lift, path]))
        gripper = np.full(len(both), float(ep.source.grasp_gripper[-1]))
        return PlannedSegment("transition_1", both, gripper, method), arms, q_skill, turn

    def correction(self, ep: Episode, turn: float, q: np.ndarray, tcp_to_object: np.ndarray,
                   ee_in_object: np.ndarray) -> tuple[PlannedSegment | None, np.ndarray]:
        """A short carrying move from ``q`` to the skill re-planned for a measured grip (None when already
        there), and the re-planned skill's joint path."""
        p = self.planner
        targets = self.skill_targets(ep, turn, ee_in_object)
        p.set_obstacles(self._static(ep))
        with self._carrying(tcp_to_object):
            release = ep.source.release_index
            if np.linalg.norm(self.fk(q)[:3, 3] - targets[0][:3, 3]) < 5e-4:
                try:
                    return None, self.ik_chain("skill", targets, q, release)[0]
                except PlanError:
                    pass
            path, method, arms, _ = self.transition_into("skill", q, targets, carrying=True, optional_from=release)
        path = self._settled(path)
        gripper = np.full(len(path), float(ep.source.grasp_gripper[-1]))
        return PlannedSegment("transition_1", path, gripper, "correction_" + method), arms

    def skill(self, ep: Episode, arms: np.ndarray, turn: float = 0.0) -> PlannedSegment:
        """The replayed skill segment (its joint path from ``carry``), then ``settle_steps`` holding its end."""
        arms, grip, factor = self.retime(arms, ep.source.skill_gripper[: len(arms)])
        hold = self.config.settle_steps
        arms = np.vstack([arms, np.repeat(arms[-1:], hold, axis=0)])
        grip = np.concatenate([grip, np.repeat(grip[-1:], hold)])
        return PlannedSegment("skill", arms, grip, "replay", factor, turn)

    def plan(self, ep: Episode, seed: int) -> EpisodePlan:
        """The whole trajectory, open loop: the grip assumed to be where the grasp segment puts it."""
        self.reseed(seed)
        segments, q, ep = self.reach_sliding(ep)
        carry, arms, _, turn = self.carry(ep, q, invert(self.fk(q)) @ ep.object_pose)
        segments += [carry, self.skill(ep, arms, turn)]
        return EpisodePlan(segments, ep.object_pose, self.dt, dict(self.timings))

    def retreat(self, q: np.ndarray) -> np.ndarray:
        """Straight up by ``config.lift_m`` from where a released object was let go (the expert's back-off):
        not collision-checked, as the open fingers still straddle what they released; (N, 7), or an empty
        path where the screw cannot be solved (the next transition then starts in place)."""
        up = self.fk(q)
        up[2, 3] += self.config.lift_m
        self.planner.detach()
        self.planner.set_speed(1.0)
        with numerical_failure_is(PLANNING, "mplib screw motion of the retreat"):
            path = self.planner.screw(up, q, use_env=False)
        return np.zeros((0, 7)) if path is None else np.asarray(path, dtype=float)

    def next_object(self, ep: Episode, others: list[np.ndarray], q_start: np.ndarray | None,
                    ) -> tuple[Episode, np.ndarray, np.ndarray | None]:
        """Episode ``ep`` of a several-object trajectory with the other objects' points as obstacles, and,
        after a previous object (``q_start`` where it was released), the open hand's back-off (``retreat``)
        and the configuration it ends in (where the next reach starts)."""
        ep = replace(ep, obstacles=np.vstack(others) if others else None)
        back = np.zeros((0, 7))
        if q_start is not None:
            back = self.retreat(q_start)
            q_start = self.full_qpos(back[-1], q_start) if len(back) else q_start
        return ep, back, q_start

    def plan_objects(self, episodes: list[Episode], seed: int) -> EpisodePlan:
        """A trajectory of several objects, open loop: each object's transition, grasp, transition and skill
        in turn (named by ``object_segment_name``), the other objects obstacles where they start or, once
        placed, where the plan leaves them; the first object's symmetric turn of the goal is kept for the
        rest (a shoe rack's half turn, taken for one shoe only, would point the shoes apart)."""
        self.reseed(seed)
        poses = [ep.object_pose for ep in episodes]
        segments: list[PlannedSegment] = []
        start: np.ndarray | None = None
        symmetry = self.goal_symmetry
        try:
            for k, ep in enumerate(episodes):
                others = [self.object_points(poses[j]) for j in range(len(episodes)) if j != k]
                ep, back, start = self.next_object(ep, others, start)
                part, q, ep = self.reach_sliding(ep, start)
                part[0] = prepend(part[0], back)
                tcp_to_object = invert(self.fk(q)) @ ep.object_pose
                carry, arms, q_skill, turn = self.carry(ep, q, tcp_to_object)
                self.goal_symmetry = (turn,)
                skill = self.skill(ep, arms, turn)
                release = ep.source.release_index or len(arms)
                placed = self.full_qpos(arms[min(release, len(arms)) - 1], q_skill)
                poses[k] = self.fk(placed) @ tcp_to_object
                segments += [rename(s, object_segment_name(s.name, k, ep.source.object_index))
                             for s in [*part, carry, skill]]
                start = self.full_qpos(skill.qpos[-1], self.rest_qpos)
        finally:
            self.goal_symmetry = symmetry
        return EpisodePlan(segments, episodes[0].object_pose, self.dt, dict(self.timings))

    def reseed(self, seed: int) -> None:
        """Start an episode: the random IK restarts and the seeded RRT draw from generators seeded by
        ``seed`` (the same seed gives the same paths); IK and transition time are counted afresh."""
        self.rng = np.random.RandomState(seed % (2**31))
        self.planner.rng = np.random.RandomState((seed + 1) % (2**31))
        self.timings = {"ik_s": 0.0, "transition_s": 0.0}


def object_segment_name(name: str, k: int, object_index: int) -> str:
    """A segment's name in a trajectory of several objects, where the ``k``-th object handled is object
    ``object_index``: its transitions are numbered on through the whole trajectory (``transition_{2k}``
    before its grasp, ``transition_{2k+1}`` before its skill), its replayed segments carry the object's
    index (``grasp_{i}``, ``skill_{i}``)."""
    if name.startswith("transition_"):
        return f"transition_{2 * k + int(name.rsplit('_', 1)[1])}"
    return f"{name}_{object_index}"


def rename(segment: PlannedSegment, name: str) -> PlannedSegment:
    return replace(segment, name=name)


def prepend(segment: PlannedSegment, path: np.ndarray) -> PlannedSegment:
    """``segment`` with the joint path ``path`` (held at its gripper command) before it."""
    if not len(path):
        return segment
    return replace(segment, qpos=np.vstack([path, segment.qpos]),
                   gripper=np.concatenate([np.full(len(path), segment.gripper[0]), segment.gripper]))


@dataclass(frozen=True)
class Episode:
    """What one generated trajectory is for: a source, the new mesh's points, its pose, the goal's pose."""

    source: SourceTrajectory
    affording_point: np.ndarray  #: new mesh, canonical frame
    function_point: np.ndarray
    object_pose: np.ndarray  #: T', 4x4
    goal_pose: np.ndarray  #: 4x4
    grasp_adjust: np.ndarray = field(default_factory=lambda: np.eye(4))  #: ``grasp_turn``'s, object frame
    #: unit direction (object frame) along which the grasp may slide on what it holds (``grasp_slide_axis``);
    #: zeros: it may not
    slide_axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    grasp_shift: np.ndarray = field(default_factory=lambda: np.zeros(3))  #: the slide taken, object frame, m
    #: world points of the task's other objects where they are now (several objects: the shoe not in hand),
    #: obstacles for every stage of this object; None: none
    obstacles: np.ndarray | None = None
    #: a pour: the tilt (degrees) its skill must reach to empty the vessel toward the function point
    #: (``AffordGenEnv.pour_tilt_deg``; ``replay.carry_tilt_on``); None: the skill's tilt as replayed
    pour_tilt_deg: float | None = None


#: Even surface samples of the last few meshes asked about, by content: every replayed source segment asks
#: ``local_axis`` about the same source and target meshes, and each sampling takes 50 ms (a tenth of an attempt)
_SAMPLES: dict[str, np.ndarray] = {}
_SAMPLED_MESHES = 8


def _even_samples(mesh: trimesh.Trimesh, count: int = 20000) -> np.ndarray:
    """``trimesh.sample.sample_surface_even(mesh, count, seed=0)``'s points, cached by the mesh's content."""
    key = f"{mesh.identifier_hash}:{count}"
    if key not in _SAMPLES:
        while len(_SAMPLES) >= _SAMPLED_MESHES:
            _SAMPLES.pop(next(iter(_SAMPLES)))
        points, _ = trimesh.sample.sample_surface_even(mesh, count, seed=0)
        _SAMPLES[key] = np.array(points)
        _SAMPLES[key].flags.writeable = False
    return _SAMPLES[key]


def local_axis(mesh: trimesh.Trimesh, point: np.ndarray, normal: np.ndarray, radius: float,
               slab: float = 0.006) -> tuple[np.ndarray, float]:
    """The long direction of the surface around ``point`` seen along ``normal``, and how elongated it is
    (ratio of its two spreads; near 1 for a round patch). Only the surface within ``slab`` of the point
    along ``normal`` counts -- what the fingers can reach, not a blade below the handle."""
    samples = _even_samples(mesh)
    n = normal / np.linalg.norm(normal)
    rel = samples - point
    depth = rel @ n
    flat = rel - np.outer(depth, n)
    keep = (np.abs(depth) < slab) & (np.linalg.norm(flat, axis=1) < radius)
    flat = flat[keep]
    if len(flat) < 10:
        return np.zeros(3), 1.0
    _, spread, vt = np.linalg.svd(flat - flat.mean(axis=0), full_matrices=False)
    return vt[0], float(spread[0] / max(spread[1], 1e-9))


def grasp_turn(source_mesh: trimesh.Trimesh, source_point: np.ndarray, target_mesh: trimesh.Trimesh,
               target_point: np.ndarray, approach: np.ndarray, radius: float = 0.03,
               min_elongation: float = 1.5) -> np.ndarray:
    """A turn (4x4, object frame) of the grasp about its approach axis through the new affording point.

    The paper moves the grasp with the affording point and keeps its orientation. Where what is grasped
    runs another way on the new mesh -- a knife's handle along the blade, a panel saw's closed grip
    across it -- the fingers would close along the handle instead of across it. The grasp is therefore
    turned by the angle between the long directions of the two surfaces around the affording points,
    seen along the approach (modulo a half turn); no turn where either patch is roundish.
    """
    from affordgen_ops.experts.base import rot_axis

    n = np.asarray(approach, dtype=float) / np.linalg.norm(approach)
    d_s, e_s = local_axis(source_mesh, np.asarray(source_point, dtype=float), n, radius)
    d_t, e_t = local_axis(target_mesh, np.asarray(target_point, dtype=float), n, radius)
    out = np.eye(4)
    if min(e_s, e_t) < min_elongation:
        return out
    angle = float(np.arctan2(np.dot(np.cross(d_s, d_t), n), np.dot(d_s, d_t)))
    angle = (angle + np.pi / 2) % np.pi - np.pi / 2  # a grip's long direction has no sign
    turn = np.eye(4)
    turn[:3, :3] = rot_axis(n, angle)
    shift, back = np.eye(4), np.eye(4)
    shift[:3, 3] = target_point
    back[:3, 3] = -np.asarray(target_point, dtype=float)
    return shift @ turn @ back


def grasp_slide_axis(target_mesh: trimesh.Trimesh, target_point: np.ndarray, approach: np.ndarray,
                     radius: float = 0.03, min_elongation: float = 1.5) -> np.ndarray:
    """The direction (object frame, unit) a grasp at ``target_point`` may slide along: the long direction
    of the surface the fingers reach, seen along the approach (``local_axis``), where that surface is a
    bar (elongated); zeros where it is roundish, and a slide would leave what is held."""
    n = np.asarray(approach, dtype=float) / np.linalg.norm(approach)
    axis, elongation = local_axis(target_mesh, np.asarray(target_point, dtype=float), n, radius)
    if elongation < min_elongation or not np.any(axis):
        return np.zeros(3)
    return axis / np.linalg.norm(axis)


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle between two poses' orientations, radians."""
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))
