"""The simulation check: run a generated trajectory in the task's environment and record what happened.

Every generated trajectory is executed on its mesh at its pose (MimicGen and CPGen do this; the paper
does not say it does). Per control step it records the state the physics reached *before* that step's
action -- joint positions, TCP pose, finger opening, the object's and the goal's poses, whether the
gripper holds the object, and the object's contacts with the goal and the table (what the hanging and
cutting successes depend on) -- so the point-cloud stage later renders what the physics did, not what
the plan hoped. The task's physical success (``sim.success.physical_*``: contacts, speeds, poses and the
mesh's own geometry, never the keypoints the trajectory was planned from) decides at the end, the keypoint
verdict recorded beside it (``Execution.keypoint_success``); an object lost from the
gripper before the skill ends the episode early, as a task failure that says where.

Closed loop (``PlanConfig.closed_loop``, the default): a grasped object never sits in the hand exactly
where the plan put it (it pivots about the fingers as it is lifted and carried), and the skill moves the
function point relative to the goal, so an error in the grip is an error at the function point. As
MimicGen does per subtask, the run re-measures the grip in the simulator and re-plans from it: once
when the gripper has closed (the carry and the skill), and again when the carry arrives (the skill,
with a short corrective move, if the measured grip moves the function point by more than
``PlanConfig.regrasp_tolerance_m``).

Speed (``fast``, the default; ``fast=False`` runs the earlier code path, for before/after measurements).
The recorder reads the step's contact forces in one pass over the scene's contacts, each looked up by its
two bodies, instead of one full pass per pair through ManiSkill (4 pairs a step per object: most of the
recording's time), and each segment's joint targets are computed at once and set on SAPIEN's joints
directly (``DirectDrive``), not through ManiSkill's controllers step by step. The recorded states are
the same: the same contacts summed in the same order, the same float32 targets
(``tests/test_mesh_setup_cache.py`` compares both paths step by step and a whole generated parquet).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from affordgen_ops.sim.scene import TablePose, pose_matrix
from affordgen_ops.trajectories.plan import Episode, EpisodePlan, EpisodePlanner, PlanError, PlannedSegment
from affordgen_ops.trajectories.replay import invert


@dataclass
class Execution:
    """What one run in the simulator gave."""

    success: bool
    failure_reason: str  #: "" | "ik" | "planning" (a re-plan failed) | "task"
    detail: str  #: "" on success, else which checks failed or where the object was lost
    segments: list[PlannedSegment]  #: what was planned and executed, in order
    actions: np.ndarray  #: (steps, 8) what was sent
    observed: dict[str, np.ndarray]  #: per-step arrays (see ``OBSERVED``), ``steps`` rows each
    checks: dict[str, bool] = field(default_factory=dict)  #: the physical verdict's (the success's)
    metrics: dict[str, float] = field(default_factory=dict)  #: physical, and the keypoint verdict's as keypoint_*
    simulation_s: float = 0.0  #: stepping the physics and recording
    planning_s: float = 0.0  #: everything else: replay, IK, transition planning, measuring the grip
    planner_timings: dict[str, float] = field(default_factory=dict)  #: ik_s and transition_s of the planning
    #: the keypoint verdict recorded beside the physical one (None where the run never reached a verdict)
    keypoint_success: bool | None = None
    keypoint_checks: dict[str, bool] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.actions)


#: Observed per-step fields and their widths.
OBSERVED = {"qpos": 9, "ee_pose": 7, "gripper_width": 1, "object_pose": 7, "goal_pose": 7,
            "grasped": 1, "contact_goal": 1, "contact_table": 1}
#: Per-step fields of each further object ``j`` of a task with several objects, ``object_{j}_`` before each
#: (object 0's are ``OBSERVED``'s unprefixed ``object_pose``, ``grasped``, ``contact_goal``, ``contact_table``).
OBSERVED_PER_OBJECT = {"pose": 7, "grasped": 1, "contact_goal": 1, "contact_table": 1}


def observed_fields(num_objects: int) -> dict[str, int]:
    """``OBSERVED``, and for a task with several objects each further object's ``object_{j}_*`` fields."""
    out = dict(OBSERVED)
    for j in range(1, num_objects):
        out.update({f"object_{j}_{k}": w for k, w in OBSERVED_PER_OBJECT.items()})
    return out


#: Contact force (N) each finger must press on the object with for the step to count as ``grasped``
#: (ManiSkill's ``Panda.is_grasping`` threshold).
GRASP_FORCE_N = 0.5


class Recorder:
    """Collects the observed state of the environment, one call per control step.

    It reads SAPIEN's own poses (position + wxyz quaternion) rather than ManiSkill's batched tensors:
    the same values, a hundred times cheaper, which matters at hundreds of steps per episode. ``fast``
    reads every contact force a step needs in one pass over the scene's contacts.
    """

    def __init__(self, env, capacity: int, fast: bool = True) -> None:
        u = env.unwrapped
        self.u = u
        self.rows = {k: np.zeros((capacity, w), dtype=np.float64) for k, w in observed_fields(len(u.objects)).items()}
        self.n = 0
        self.articulation = u.agent.robot._objs[0]
        self.tcp = u.agent.tcp._objs[0]
        self.object = u.objects[0]._objs[0]
        self.objects = [obj._objs[0] for obj in u.objects]
        self.goal = u.goal._objs[0]
        self.fingers = (u.agent.finger1_link, u.agent.finger2_link)
        self.fast = fast
        #: the pairs recorded each step, in the order ``_step_forces`` returns them
        self.pairs = [pair for obj in u.objects
                      for pair in ((self.fingers[0], obj), (self.fingers[1], obj), (obj, u.goal),
                                   (obj, u.table_scene.table))]
        #: (body, body) of a contact -> the pairs it adds to, with the sign it adds with. SAPIEN hands out
        #: the same Python object for a body every time (held here), so the lookup is one dict access.
        self._wanted: dict[tuple, list[tuple[int, float]]] = {}
        for k, (a, b) in enumerate(self.pairs):
            ia, ib = a._bodies[0], b._bodies[0]
            self._wanted.setdefault((ia, ib), []).append((k, 1.0))
            self._wanted.setdefault((ib, ia), []).append((k, -1.0))

    def _step_forces(self) -> list[float]:
        """The magnitude of each of ``pairs``' contact force now (N).

        Fast: one pass over the scene's contacts, each looked up by its two bodies, its points' impulses
        added in the order ManiSkill's pairwise query adds them (``np.sum`` over a few rows adds them one
        after the other), without its one full pass per pair."""
        if not self.fast:
            return [self._force(a, b) for a, b in self.pairs]
        total = np.zeros((len(self.pairs), 3))
        wanted = self._wanted
        for contact in self.u.scene.px.get_contacts():
            hits = wanted.get(tuple(contact.bodies))
            if hits:
                points = contact.points
                if not points:
                    continue  # no impulse to add
                impulse = points[0].impulse
                for point in points[1:]:
                    impulse = impulse + point.impulse
                for k, sign in hits:
                    total[k] += sign * impulse
        return (np.linalg.norm(total, axis=1) / self.u.scene.px.timestep).tolist()

    def _force(self, a, b) -> float:
        return float(np.linalg.norm(self.u.scene.get_pairwise_contact_forces(a, b)[0].cpu().numpy()))

    def __call__(self) -> None:
        if self.n == len(self.rows["qpos"]):
            self.rows = {k: np.vstack([v, np.zeros_like(v)]) for k, v in self.rows.items()}
        t, r = self.n, self.rows
        qpos = self.articulation.qpos
        r["qpos"][t] = qpos
        for key, entity in (("ee_pose", self.tcp), ("object_pose", self.object), ("goal_pose", self.goal)):
            pose = entity.pose
            r[key][t, :3] = pose.p
            r[key][t, 3:] = pose.q
        r["gripper_width"][t] = qpos[-2] + qpos[-1]
        forces = self._step_forces()
        for j in range(len(self.objects)):
            left, right, goal, table = forces[4 * j: 4 * j + 4]
            prefix = "" if j == 0 else f"object_{j}_"
            if j:
                pose = self.objects[j].pose
                r[f"object_{j}_pose"][t, :3] = pose.p
                r[f"object_{j}_pose"][t, 3:] = pose.q
            r[prefix + "grasped"][t] = left >= GRASP_FORCE_N and right >= GRASP_FORCE_N
            r[prefix + "contact_goal"][t] = goal > 1e-3
            r[prefix + "contact_table"][t] = table > 1e-3
        self.n += 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: v[: self.n] for k, v in self.rows.items()}


def advance(env, action: np.ndarray) -> None:
    """One control step of the physics, without computing the observation, reward and success info.

    ``BaseEnv.step`` is ``_step_action`` plus those, which for these tasks costs as much again as the
    physics (the success check every step); the state reached is the same.
    """
    u = env.unwrapped
    step_action = getattr(u, "_step_action", None)
    if step_action is None:
        env.step(action)
        return
    step_action(action)
    u._elapsed_steps += 1


class DirectDrive:
    """One control step of ``pd_joint_pos`` with the joint targets set on SAPIEN's joints directly.

    ManiSkill's controllers turn each step's action into drive targets with a dozen small tensor
    operations, then set each joint's target through its batched wrapper: a third of a millisecond a
    step, on the CPU as much as the physics of a light scene. Here a whole segment's targets are computed
    at once with the controllers' own tensors and arithmetic (the gripper's clip-and-scale and mimic
    joint, elementwise, so the same float32 values), and each step only hands them to the PhysX joints
    and steps the scene as ``BaseEnv._step_action`` does. The controllers' ``before_simulation_step``
    only counts sub-steps when, as here, they do not interpolate; their targets are left as the last
    step's. ``applies`` says whether an environment is one this reproduces (CPU simulation, the
    ``pd_joint_pos`` arm and mimic gripper without deltas or interpolation).
    """

    def __init__(self, env) -> None:
        u = env.unwrapped
        self.u = u
        controllers = u.agent.controller.controllers
        self.arm, self.gripper = controllers["arm"], controllers["gripper"]
        self.joints = [j._objs[0] for j in self.arm.joints] + [j._objs[0] for j in self.gripper.joints]
        self.arm_dims = u.agent.controller.action_mapping["arm"]
        self.gripper_dims = u.agent.controller.action_mapping["gripper"]

    @staticmethod
    def applies(env) -> bool:
        from mani_skill.agents.controllers.pd_joint_pos import PDJointPosController, PDJointPosMimicController

        u = env.unwrapped
        if u.gpu_sim_enabled or u.agent.control_mode != "pd_joint_pos":
            return False
        controllers = getattr(u.agent.controller, "controllers", {})
        arm, gripper = controllers.get("arm"), controllers.get("gripper")
        return (type(arm) is PDJointPosController and type(gripper) is PDJointPosMimicController
                and len(controllers) == 2
                and not any(c.config.use_delta or c.config.interpolate for c in (arm, gripper)))

    def targets(self, actions):
        """(N, 9) float32 joint targets of (N, 8) float32 actions, as the controllers compute them."""
        import torch

        arm = actions[:, slice(*self.arm_dims)]
        if self.arm._normalize_action:
            arm = self.arm._clip_and_scale_action(arm)
        grip = actions[:, slice(*self.gripper_dims)]
        if self.gripper._normalize_action:
            grip = self.gripper._clip_and_scale_action(grip)
        g = self.gripper
        fingers = torch.zeros((len(actions), len(g.joints)), dtype=grip.dtype)
        fingers[:, g.control_joint_indices] = grip
        fingers[:, g.mimic_joint_indices] = (fingers[:, g.mimic_control_joint_indices] * g._multiplier[None, :]
                                             + g._offset[None, :])
        return torch.cat([arm, fingers], dim=1).numpy()

    def step(self, target) -> None:
        """One control step towards ``target`` (a row of ``targets``)."""
        u = self.u
        for k, joint in enumerate(self.joints):
            joint.drive_target = target[k: k + 1]
        u._before_control_step()
        for _ in range(u._sim_steps_per_control):
            u._before_simulation_step()
            u.scene.step()
            u._after_simulation_step()
        u._after_control_step()
        u._elapsed_steps += 1

    def finish(self, target) -> None:
        """Leave the controllers' targets where the last step put them."""
        import torch

        last = torch.from_numpy(np.asarray(target, dtype=np.float32))[None]
        self.arm._target_qpos = last[:, : len(self.arm.joints)].clone()
        self.gripper._target_qpos = last[:, len(self.arm.joints):].clone()


def drive_lag_s(env) -> float:
    """How far (s) the arm's PD joint drives trail a moving target: damping / stiffness."""
    config = env.unwrapped.agent.controller.controllers["arm"].config
    stiffness = np.atleast_1d(np.asarray(config.stiffness, dtype=float))
    damping = np.atleast_1d(np.asarray(config.damping, dtype=float))
    return float(np.mean(damping / stiffness))


class _Run:
    """Steps the environment through planned segments, recording every step."""

    def __init__(self, env, lead_s: float, capacity: int = 1024, fast: bool = True) -> None:
        self.env = env
        self.u = env.unwrapped
        self.lead_s = lead_s
        self.recorder = Recorder(env, capacity, fast)
        self.drive = DirectDrive(env) if fast and DirectDrive.applies(env) else None
        self.segments: list[PlannedSegment] = []
        self.actions: list[np.ndarray] = []
        self.seconds = 0.0

    def run(self, segments: list[PlannedSegment]) -> None:
        import time

        start = time.perf_counter()
        actions = EpisodePlan(segments, np.eye(4), float(self.u.control_timestep)).actions(self.lead_s)
        self.segments.extend(segments)
        self.actions.append(actions)
        if self.drive is not None and len(actions):
            import torch

            targets = self.drive.targets(torch.from_numpy(np.ascontiguousarray(actions, dtype=np.float32)))
            for target in targets:
                self.recorder()
                self.drive.step(target)
            self.drive.finish(targets[-1])
        else:
            for action in actions:
                self.recorder()
                advance(self.env, action)
        self.seconds += time.perf_counter() - start

    def holding(self, i: int = 0) -> bool:
        return bool(self.u.is_grasping(i))

    def grip(self, i: int = 0) -> np.ndarray:
        """Object ``i``'s pose in the TCP's frame, as the simulator has it now."""
        tcp, obj = self.recorder.tcp.pose, self.recorder.objects[i].pose
        return invert(pose_matrix(tcp.p, tcp.q)) @ pose_matrix(obj.p, obj.q)

    def result(self, success: bool, reason: str, detail: str, verdict=None, planning_s: float = 0.0,
               planner_timings: dict[str, float] | None = None, keypoint=None) -> Execution:
        actions = np.vstack(self.actions) if self.actions else np.zeros((0, 8), np.float32)
        metrics = dict(verdict.metrics) if verdict else {}
        if keypoint is not None:
            metrics.update({f"keypoint_{k}": v for k, v in keypoint.metrics.items()})
        return Execution(success, reason, detail, self.segments, actions, self.recorder.arrays(),
                         dict(verdict.checks) if verdict else {}, metrics,
                         self.seconds, planning_s, dict(planner_timings or {}),
                         None if keypoint is None else bool(keypoint.success),
                         dict(keypoint.checks) if keypoint is not None else {})


def run_episode(env, planner: EpisodePlanner, episode: Episode, pose: TablePose, seed: int,
                lead_s: float = 0.0, fresh_scene: bool = True, fast: bool = True) -> Execution:
    """Plan and run one episode on the object at ``pose``: closed loop if ``planner.config.closed_loop``.

    ``fresh_scene`` rebuilds the simulator's scene first (0.3-0.7 s): PhysX carries contact state from one
    episode into the next, so without it the same episode run after a different one can grasp a
    fraction of a millimetre differently and end differently; with it, an episode's outcome depends on
    its seed alone. A failed (re-)plan ends the run with reason ``ik`` or ``planning`` and the steps run
    so far. ``fast``: the recorder's one-pass contacts (module docstring); False, the earlier code path.
    """
    import time

    start = time.perf_counter()
    config = planner.config
    planner.reseed(seed)
    env.reset(seed=seed, options={"object_pose": pose, "reconfigure": fresh_scene})
    run = _Run(env, lead_s, fast=fast)

    def finish(success: bool, reason: str, detail: str, verdict=None, keypoint=None) -> Execution:
        return run.result(success, reason, detail, verdict, time.perf_counter() - start - run.seconds,
                          planner.timings, keypoint)

    try:
        segments, q, episode = planner.reach_sliding(episode)  # the grasp as reached (slid, if it had to be)
        run.run(segments)
        if not run.holding():
            return finish(False, "task", "the gripper closed but does not hold the object")
        grip = run.grip() if config.closed_loop else invert(planner.fk(q)) @ episode.object_pose
        carry, arms, q, turn = planner.carry(episode, q, grip, invert(grip) if config.closed_loop else None)
        run.run([carry])
        if not run.holding():
            return finish(False, "task", "the object left the gripper during transition_1")
        arms = _regrip(run, planner, episode, turn, q, grip, arms)
        skill = planner.skill(episode, arms, turn)
        run.run([skill])
        _settle(run, config, skill, turn)
    except PlanError as failure:
        return finish(False, failure.reason, failure.detail)
    return _verdict(run, finish)


def _regrip(run: _Run, planner: EpisodePlanner, episode: Episode, turn: float, q: np.ndarray, grip: np.ndarray,
            arms: np.ndarray, i: int = 0, named=lambda segment: segment) -> np.ndarray:
    """Closed loop, on arrival: where object ``i``'s grip has shifted the function point by more than the
    tolerance since ``grip``, a short corrective move and the skill's joint path from the grip measured now;
    otherwise (or open loop, or no correction found) ``arms`` as planned."""
    config = planner.config
    if not config.closed_loop:
        return arms
    measured = run.grip(i)
    point = np.r_[episode.function_point, 1.0]
    if np.linalg.norm((measured @ point)[:3] - (grip @ point)[:3]) <= config.regrasp_tolerance_m:
        return arms
    try:
        fix, fixed_arms = planner.correction(episode, turn, q, measured, invert(measured))
    except PlanError:
        return arms  # the skill as planned at the grasp: a grip error, no worse than open loop
    if fix is None:
        return fixed_arms
    run.run([named(fix)])
    return fixed_arms


#: Steps of each settling hold, and the window the object's mean speed is measured over.
REST_WINDOW_STEPS = 10


def _settle(run: _Run, config, skill: PlannedSegment, turn: float, i: int = 0) -> None:
    """Hold the skill's last pose while object ``i`` still moves (a released mug may swing), in 10-step holds.

    ``config.rest_from_path``: "moves" is the object's mean speed over the last window of recorded poses
    (``path_speeds``), which a swing shows and a solver's standing velocity (an object pressed into
    another, or held) does not; otherwise the velocity PhysX reports now."""
    n = REST_WINDOW_STEPS
    hold = PlannedSegment(skill.name, np.repeat(skill.qpos[-1:], n, axis=0), np.repeat(skill.gripper[-1:], n),
                          "settle", 1.0, turn)
    for _ in range(config.max_extra_settle_steps // n):
        linear, angular = path_speeds(run, i, n) if config.rest_from_path else run.u.speeds(i)
        if linear <= config.rest_speed_m_s and angular <= config.rest_angular_speed_rad_s:
            break
        run.run([hold])


def path_speeds(run: _Run, i: int, steps: int) -> tuple[float, float]:
    """Object ``i``'s mean linear (m/s) and angular (rad/s) speed along its path over the last ``steps``
    control steps: the recorded poses and the pose now, the distance and angle between consecutive ones
    summed and divided by the time."""
    key = "object_pose" if i == 0 else f"object_{i}_pose"
    recorded = run.recorder.rows[key][max(0, run.recorder.n - steps): run.recorder.n]
    now = run.recorder.objects[i].pose
    poses = np.vstack([recorded, np.r_[now.p, now.q][None]])
    if len(poses) < 2:
        return float("inf"), float("inf")
    seconds = (len(poses) - 1) * float(run.u.control_timestep)
    linear = float(np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1).sum())
    dots = np.abs(np.einsum("ij,ij->i", poses[:-1, 3:], poses[1:, 3:]))
    angular = float((2.0 * np.arccos(np.clip(dots, 0.0, 1.0))).sum())
    return linear / seconds, angular / seconds


def _verdict(run: _Run, finish) -> Execution:
    """The task's success on the scene as the run left it: the physical verdict decides (``sim.success``,
    no keypoint), the keypoint verdict is recorded beside it."""
    verdict, keypoint = run.u.verdicts()
    detail = "" if verdict.success else "unmet: " + ", ".join(verdict.failed())
    return finish(bool(verdict.success), "" if verdict.success else "task", detail, verdict, keypoint)


def run_objects_episode(env, planner: EpisodePlanner, episodes: list[Episode], poses: list[TablePose], seed: int,
                        lead_s: float = 0.0, fresh_scene: bool = True, fast: bool = True) -> Execution:
    """``run_episode`` for a task of several objects (shoe organizing): ``episodes[k]`` grasps and places
    object ``episodes[k].source.object_index``, in order, every object starting at its ``poses`` entry.

    Each object is handled as one object is (closed loop: the grip measured after the grasp and on
    arrival), the other objects obstacles where the simulator has them when its turn comes (the placed
    shoe on the shelf, the waiting one on the table). Between objects the open hand backs straight up
    (``EpisodePlanner.retreat``), as the expert does. The first object's symmetric turn of the goal is
    kept for the others. Segments are named by ``plan.object_segment_name``; the verdict is the task's
    own, over every object, once the last is placed.
    """
    import time

    start = time.perf_counter()
    planner.reseed(seed)
    env.reset(seed=seed, options={"object_poses": list(poses), "reconfigure": fresh_scene})
    run = _Run(env, lead_s, fast=fast)
    symmetry = planner.goal_symmetry

    def finish(success: bool, reason: str, detail: str, verdict=None, keypoint=None) -> Execution:
        return run.result(success, reason, detail, verdict, time.perf_counter() - start - run.seconds,
                          planner.timings, keypoint)

    try:
        return _run_objects(run, planner, episodes, finish)
    finally:
        planner.goal_symmetry = symmetry


def _run_objects(run: _Run, planner: EpisodePlanner, episodes: list[Episode], finish) -> Execution:
    """The body of ``run_objects_episode``: every object in turn, then the task's verdict."""

    from affordgen_ops.trajectories.plan import object_segment_name, prepend, rename

    config = planner.config
    u = run.u
    q_start: np.ndarray | None = None
    try:
        for k, episode in enumerate(episodes):
            i = episode.source.object_index

            def named(segment: PlannedSegment, k: int = k, i: int = i) -> PlannedSegment:
                return rename(segment, object_segment_name(segment.name, k, i))

            others = [planner.object_points(u.object_matrix(j)) for j in range(len(u.objects)) if j != i]
            episode, back, q_start = planner.next_object(episode, others, q_start)
            segments, q, episode = planner.reach_sliding(episode, q_start)
            segments[0] = prepend(segments[0], back)
            run.run([named(s) for s in segments])
            if not run.holding(i):
                return finish(False, "task", f"the gripper closed but does not hold object {i}")
            grip = run.grip(i) if config.closed_loop else invert(planner.fk(q)) @ episode.object_pose
            carry, arms, q, turn = planner.carry(episode, q, grip, invert(grip) if config.closed_loop else None)
            planner.goal_symmetry = (turn,)
            run.run([named(carry)])
            if not run.holding(i):
                return finish(False, "task", f"object {i} left the gripper during {named(carry).name}")
            arms = _regrip(run, planner, episode, turn, q, grip, arms, i, named)
            skill = named(planner.skill(episode, arms, turn))
            run.run([skill])
            _settle(run, config, skill, turn, i)
            q_start = planner.full_qpos(skill.qpos[-1], planner.rest_qpos)
    except PlanError as failure:
        return finish(False, failure.reason, failure.detail)
    return _verdict(run, finish)
