"""The source demonstration as generation reads it: its segments, its commanded poses, its frames.

From a recorded demonstration (``demos.read_demo``) and its annotations (grasp time, skill segment,
affording and function points) this module derives what the replay formulas need:

- the **grasp segment** ``[approach_start, grasp_end]``: from where the end effector last rested before
  closing in on the object (the pre-grasp) through the gripper's closing, up to the moment it starts
  lifting. The lift itself is left to the planned transition: it is a free motion in the world (up),
  which in the object's frame would point sideways for an object turned by a cross-category alignment;
- the **transitions**: before the grasp segment (from the robot's start) and between the grasp and the
  skill; both are re-planned for every new mesh and pose, so nothing of the source's is kept;
- the **skill segment** ``[skill_start, skill_end)``, as annotated.

A demonstration of several objects (shoe organizing: two shoes, one after the other) is annotated with
one grasp-and-skill segment per object (``demos.SkillSegment.object_index``); ``prepare_sources`` makes
one ``SourceTrajectory`` per segment, each in its own object's frames and referenced to its own place on
the goal (``goal_reference(task, i)``: the goal's i-th keypoint, the rack's ``shelf_left`` for the first
shoe and ``shelf_right`` for the second). The grasp segment of a later object is looked for only after
the previous object's skill ended.

End-effector poses are the *commanded* ones (forward kinematics of the joint targets the demonstration
sent), not the measured ones: a replay commands joint targets too, so commanded maps onto commanded, and
any tracking lag of the source is reproduced rather than added twice.

Cross-category tasks replay a demonstration recorded on another category (mug pouring from teapot
pouring): for the grasp, the source object's frame is turned into the target category's canonical frame
by the task's ``source_alignment`` (``conventions.TaskSpec``), the same turn ``task_source.TaskSource``
applies to the source mesh and its points; for the skill, by that turn's part about the vertical only
(``skill_alignment``), so that the target keeps its own up while it acts on the goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from affordgen_ops.conventions import TASKS, TaskSpec
from affordgen_ops.demos import Demo, DemoError, read_demo
from affordgen_ops.errors import AffordGenError
from affordgen_ops.trajectories.replay import ee_to_function_point, invert

#: The end effector counts as resting when its commanded position moves less than this per control step.
REST_STEP_M = 0.0015
#: The pre-grasp is at least this far from the grasp pose, and at most ``MAX_APPROACH_M``.
MIN_APPROACH_M = 0.03
MAX_APPROACH_M = 0.15
#: Without a rest in that band, the approach starts where the end effector was this far from the grasp.
FALLBACK_APPROACH_M = 0.08
#: After the grasp, the lift starts once the commanded position has left the grasp pose by this much.
LIFT_START_M = 0.003


@dataclass(frozen=True)
class SegmentBounds:
    """Control steps of a source demonstration's segments."""

    approach_start: int  #: first step of the grasp segment (the pre-grasp)
    grasp_step: int  #: the grasp time (gripper starts closing), from the demonstration's annotations
    grasp_end: int  #: last step of the grasp segment (closed, not yet lifting); inclusive
    skill_start: int
    skill_end: int  #: exclusive

    def to_json(self) -> dict[str, int]:
        return dict(vars(self))


def table_pose_matrix(pose: np.ndarray) -> np.ndarray:
    """``pose`` reduced to a pose resting on the table: its x, y and yaw kept, z = 0, no tilt.

    The source object's initial frame is taken this way so that the few millimetres it settles and the
    tiny tilt it rests with do not end up in every generated trajectory.
    """
    pose = np.asarray(pose, dtype=float)
    yaw = np.arctan2(pose[1, 0], pose[0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:2, 3] = pose[:2, 3]
    return out


def split_segments(ee_world: np.ndarray, object_init: np.ndarray, grasp_step: int, skill_start: int,
                   skill_end: int, earliest: int = 0) -> SegmentBounds:
    """Where the grasp segment starts and ends, from the commanded end-effector poses.

    The approach starts at the latest rest of the end effector that lies between ``MIN_APPROACH_M`` and
    ``MAX_APPROACH_M`` from the grasp pose (in the object's frame), else where it was last
    ``FALLBACK_APPROACH_M`` away; the segment ends just before the end effector leaves the grasp pose.
    ``earliest`` bounds the search from below: a later object's approach starts after the previous
    object's skill (whose hand poses mean nothing in this object's frame).
    """
    n = len(ee_world)
    if not 0 <= earliest < grasp_step < skill_start < skill_end <= n:
        raise AffordGenError(f"segments out of order: grasp {grasp_step}, skill [{skill_start}, {skill_end}) "
                             f"in {n} steps")
    local = invert(object_init) @ np.asarray(ee_world, dtype=float)
    positions = local[:, :3, 3]
    distance = np.linalg.norm(positions - positions[grasp_step], axis=1)
    step = np.r_[np.linalg.norm(np.diff(positions, axis=0), axis=1), np.inf]
    before = np.arange(earliest, grasp_step)
    resting = before[(step[before] < REST_STEP_M) & (distance[before] >= MIN_APPROACH_M)
                     & (distance[before] <= MAX_APPROACH_M)]
    if len(resting):
        approach = int(resting[-1])
    else:
        far = before[distance[before] >= FALLBACK_APPROACH_M]
        approach = int(far[-1]) if len(far) else earliest
    after = np.arange(grasp_step + 1, skill_start)
    moving = after[distance[after] > LIFT_START_M]
    grasp_end = int(moving[0]) - 1 if len(moving) else skill_start - 1
    grasp_end = max(grasp_end, grasp_step)
    return SegmentBounds(approach, grasp_step, grasp_end, skill_start, skill_end)


@dataclass
class SourceTrajectory:
    """One source demonstration, ready to be replayed on new meshes (every frame in target terms)."""

    path: Path
    task: str  #: the task being generated
    demo_task: str  #: the task the demonstration was recorded in (differs for cross-category tasks)
    bounds: SegmentBounds
    ee: np.ndarray  #: (T, 4, 4) commanded TCP poses, world
    gripper: np.ndarray  #: (T,) gripper command (+1 open, -1 closed)
    object_init: np.ndarray  #: 4x4, the object's (aligned) frame resting on the table when grasped
    object_at_skill: np.ndarray  #: 4x4, the object's frame (skill-aligned), measured, when the skill starts
    goal: np.ndarray  #: 4x4, the goal's working point (``goal_reference``) in the world when the skill starts
    affording_point: np.ndarray  #: aligned object frame
    function_point: np.ndarray  #: skill-aligned object frame
    mesh_path: Path | None = None  #: the demonstrated object's mesh (its own canonical frame), if recorded
    alignment: np.ndarray = field(default_factory=lambda: np.eye(4))  #: its canonical frame -> the target's
    skill_alignment: np.ndarray = field(default_factory=lambda: np.eye(4))  #: ``skill_alignment`` of the task
    object_index: int = 0  #: which of the task's objects this segment grasps and places (0 for one object)

    def load_mesh(self):
        """The demonstrated object's mesh in the target category's frame, or None if the demo names none."""
        import trimesh

        if self.mesh_path is None:
            return None
        if not Path(self.mesh_path).is_file():
            raise DemoError(self.path, f"the demonstrated object's mesh {self.mesh_path} is not there")
        mesh = trimesh.load(self.mesh_path, force="mesh", process=False)
        mesh.apply_transform(self.alignment)
        return mesh

    @property
    def grasp_poses(self) -> np.ndarray:
        b = self.bounds
        return self.ee[b.approach_start : b.grasp_end + 1]

    @property
    def grasp_gripper(self) -> np.ndarray:
        b = self.bounds
        return self.gripper[b.approach_start : b.grasp_end + 1]

    @property
    def skill_poses(self) -> np.ndarray:
        b = self.bounds
        return self.ee[b.skill_start : b.skill_end]

    @property
    def skill_gripper(self) -> np.ndarray:
        b = self.bounds
        return self.gripper[b.skill_start : b.skill_end]

    @property
    def release_index(self) -> int | None:
        """Index in the skill segment where the gripper opens (the object let go), or None if it never does."""
        grip = self.skill_gripper
        opened = np.nonzero((grip[1:] > 0) & (grip[:-1] <= 0))[0]
        return int(opened[0]) + 1 if len(opened) else None

    def ee_in_hand(self) -> np.ndarray:
        """The end effector in the object's (skill-aligned) frame while it holds it, measured when the skill
        starts: the grip as the skill was performed with it, slips of the lift and carry included."""
        return invert(self.object_at_skill) @ self.ee[self.bounds.skill_start]

    def ee_to_fun(self) -> np.ndarray:
        """``T_ee^fun`` of the source: its function point seen from its end effector during the skill."""
        return ee_to_function_point(self.ee_in_hand(), self.function_point)

    def approach(self) -> np.ndarray:
        """The grasp's approach direction (the TCP's z) in the object's (aligned) frame at the grasp."""
        return (invert(self.object_init) @ self.ee[self.bounds.grasp_step])[:3, 2]


def demo_task_for(task: TaskSpec) -> str:
    """The task whose demonstrations a task replays: itself, or for a cross-category task the in-category
    task of its source category acting on the same goal (mug-pour: teapot-pour)."""
    if task.source_category == task.category:
        return task.name
    for other in TASKS.values():
        if other.category == task.source_category and other.source_category == other.category \
                and other.goal_category == task.goal_category:
            return other.name
    raise AffordGenError(f"{task.name}: no in-category task of {task.source_category} acting on {task.goal_category}")


def alignment_matrix(task: TaskSpec) -> np.ndarray:
    """4x4 of ``task.source_alignment``."""
    out = np.eye(4)
    out[:3, :3] = np.asarray(task.source_alignment, dtype=float)
    return out


def skill_alignment(task: TaskSpec) -> np.ndarray:
    """The turn about the vertical nearest to the task's ``source_alignment`` (4x4).

    The source alignment says which part of the source object plays which part of the target: a mug's
    side handle is a handbag's top handle, and the grasp follows it (coming from above). In the skill the
    object must also keep its own up: a handbag threaded onto the prong as the mug was, but upright, not
    lying on its side with its body sticking out of the fingers. So the skill's function-point frames
    turn the source into the target by the alignment's part about the vertical alone (the identity for
    mug to handbag, the half turn for teapot to mug).
    """
    a = np.asarray(task.source_alignment, dtype=float)
    yaw = np.arctan2(a[1, 0] - a[0, 1], a[0, 0] + a[1, 1])
    out = np.eye(4)
    out[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    return out


def prepare_source(demo: Demo, task: TaskSpec, fk, path: Path | str = "demo") -> SourceTrajectory:
    """A single-object demonstration as a ``SourceTrajectory`` of ``task`` (``fk(arm_qpos) -> 4x4`` gives
    commanded poses): its first grasp-and-skill segment, which must grasp object 0.

    Raises ``DemoError`` naming the file when the demonstration cannot seed generation: no annotations,
    recorded in another task than ``task`` replays, or segments that do not fit.
    """
    path = Path(path)
    ann = _checked_annotations(demo, task, path)
    seg = ann.segments[0]
    if seg.object_index != 0:
        raise DemoError(path, "only single-object demonstrations are replayed (the first segment grasps object "
                              f"{seg.object_index})")
    return _segment_source(demo, task, fk, path, 0)


def prepare_sources(demo: Demo, task: TaskSpec, fk, path: Path | str = "demo",
                    num_objects: int = 1) -> list[SourceTrajectory]:
    """A demonstration as one ``SourceTrajectory`` per object, in the order it handled them.

    ``num_objects`` 1 is ``[prepare_source(...)]``. For several objects the demonstration must annotate
    one grasp-and-skill segment per object (``demos.SkillSegment``), each object once, in the order of
    the steps; each segment's grasp is found after the previous segment's skill has ended.
    """
    path = Path(path)
    if num_objects <= 1:
        return [prepare_source(demo, task, fk, path)]
    ann = _checked_annotations(demo, task, path)
    indices = [seg.object_index for seg in ann.segments]
    if sorted(indices) != list(range(num_objects)):
        raise DemoError(path, f"{task.name} needs one grasp-and-skill segment per object (0 .. {num_objects - 1}); "
                              f"the annotations have segments for objects {indices}")
    return [_segment_source(demo, task, fk, path, k) for k in range(len(ann.segments))]


def _checked_annotations(demo: Demo, task: TaskSpec, path: Path):
    expected = demo_task_for(task)
    if demo.task != expected:
        raise DemoError(path, f"recorded in {demo.task}, but {task.name} replays {expected} demonstrations")
    if demo.annotations is None:
        raise DemoError(path, "no annotations (grasp time, skill segment, affording and function points)")
    return demo.annotations


def _segment_source(demo: Demo, task: TaskSpec, fk, path: Path, k: int) -> SourceTrajectory:
    """The ``k``-th annotated grasp-and-skill segment as a ``SourceTrajectory`` of its object."""
    ann = demo.annotations
    seg = ann.segments[k]
    i = seg.object_index
    earliest = ann.segments[k - 1].skill_end if k > 0 else 0
    align = alignment_matrix(task)
    unalign = invert(align)
    skill_align = skill_alignment(task)
    ee = np.stack([fk(q[:7]) for q in demo.action])
    object_init = table_pose_matrix(demo.object_matrix(seg.grasp_step, i)) @ unalign
    try:
        bounds = split_segments(ee, object_init, seg.grasp_step, seg.skill_start, seg.skill_end, earliest)
    except AffordGenError as exc:
        raise DemoError(path, str(exc)) from None
    return SourceTrajectory(
        path=path, task=task.name, demo_task=demo.task, bounds=bounds, ee=ee,
        gripper=np.asarray(demo.gripper_command, dtype=float),
        object_init=object_init, object_at_skill=demo.object_matrix(seg.skill_start, i) @ invert(skill_align),
        goal=_pose_matrix(demo.goal_pose[seg.skill_start]) @ goal_reference(demo.task, i),
        affording_point=align[:3, :3] @ np.asarray(ann.affording_point, dtype=float),
        function_point=skill_align[:3, :3] @ np.asarray(ann.function_point, dtype=float),
        mesh_path=recorded_path(path, demo.mesh["path"]) if demo.mesh.get("path") else None, alignment=align,
        skill_alignment=skill_align, object_index=i,
    )


def recorded_path(demo_path: Path, recorded: str) -> Path:
    """A path a demo recorded, as it is meant: a relative one is relative to the directory the recorder ran
    in, which is the working directory or, when generation runs from elsewhere, one of the demo's own
    ancestors (``storage/...`` recorded from the repository root). An absolute one that is gone was moved
    with its folder after recording (``source_demos`` records inside the temporary folder it then renames
    into place; a storage root copied elsewhere): its last parts are looked for under the demo's ancestors.
    Returned as recorded if none has it."""
    path = Path(recorded)
    if path.exists():
        return path
    if path.is_absolute():
        for length in range(min(4, len(path.parts) - 1), 1, -1):  # "source_mesh/mesh.obj" at least
            tail = Path(*path.parts[-length:])
            for parent in Path(demo_path).resolve().parents:
                if (parent / tail).exists():
                    return parent / tail
        return path
    for parent in Path(demo_path).resolve().parents:
        if (parent / path).exists():
            return parent / path
    return path


def goal_reference(task_name: str, object_index: int = 0) -> np.ndarray:
    """4x4 in the goal's frame: where a task's skill is referenced -- the goal's named keypoint (the cup's
    rim centre, the rack's prong tip, the food's top centre), goal-axis-aligned.

    The same goal category comes in sizes (a handbag's rack is taller, with a longer prong, than a mug's;
    a saw's food block is longer than a knife's), so a skill replayed from another task's demonstration
    follows its function point relative to the goal's working point, not to the goal's base. With several
    objects, object ``i`` acts at the goal's ``i``-th keypoint (the shoe rack's ``shelf_left`` and
    ``shelf_right``, which are ``ShoeOrganizeEnv.place_targets()``).
    """
    from mani_skill.utils.registration import REGISTERED_ENVS

    from affordgen_ops.conventions import KEYPOINTS
    from affordgen_ops.sim import goals, register_all

    register_all()
    spec = TASKS[task_name]
    env_class = REGISTERED_ENVS[spec.env_id].cls
    goal_types = (goals.Cup, goals.MugRack, goals.FoodBlock, goals.ShoeRack)
    for klass in env_class.__mro__:
        for value in vars(klass).values():
            if isinstance(value, goal_types) and value.category == spec.goal_category:
                names = KEYPOINTS[spec.goal_category]
                if not 0 <= object_index < len(names):
                    raise AffordGenError(f"{task_name}: the {spec.goal_category} has no place for object "
                                         f"{object_index}")
                out = np.eye(4)
                out[:3, 3] = value.keypoints()[names[object_index]]
                return out
    raise AffordGenError(f"{task_name}: no {spec.goal_category} geometry on {env_class.__name__}")


def _pose_matrix(pq: np.ndarray) -> np.ndarray:
    from affordgen_ops.sim.scene import pose_matrix

    return pose_matrix(pq[:3], pq[3:])


def load_source(path: Path, task: TaskSpec, fk) -> SourceTrajectory:
    return prepare_source(read_demo(path), task, fk, path)


def load_sources(path: Path, task: TaskSpec, fk, num_objects: int = 1) -> list[SourceTrajectory]:
    """``prepare_sources`` of the demonstration file ``path``."""
    return prepare_sources(read_demo(path), task, fk, path, num_objects)


# --------------------------------------------------------------------------------------------
# Recording source demonstrations with the task's scripted expert
# --------------------------------------------------------------------------------------------


def usable_demo(path: Path) -> bool:
    """Whether a demonstration file can seed generation: successful and annotated (``record_source_demos``
    also keeps its failed episodes, without annotations)."""
    try:
        demo = read_demo(path)
    except DemoError:
        return False
    return demo.annotations is not None and demo.success is not False


def record_source_demo(task_name: str, source_dir: Path, seed: int = 0, episodes: int = 3,
                       tries: int = 8) -> list[Path]:
    """Record up to ``episodes`` successful source demonstrations of ``task_name`` into ``<source_dir>/demos/``.

    The expert (``experts.record_source_demos``) runs in the task's demonstration task (``demo_task_for``:
    teapot-pour for mug-pour) on the task's source mesh, one seed at a time from ``seed`` for at most
    ``tries`` seeds; failed episodes (and episodes the recorder cannot annotate) are skipped. Point
    clouds are left out: generation does not read them.
    """
    import shutil
    import tempfile

    from affordgen_ops.experts import record_source_demos
    from affordgen_ops.task_source import DEMOS_DIR, read_task_source

    spec = TASKS[task_name]
    demo_task = demo_task_for(spec)
    source = read_task_source(Path(source_dir))
    keypoints = {k: v.tolist() for k, v in source.canonical.keypoints.items()}
    out = Path(source_dir) / DEMOS_DIR
    kept: list[Path] = []
    failures: list[str] = []
    for s in range(seed, seed + tries):
        if len(kept) >= episodes:
            break
        with tempfile.TemporaryDirectory(dir=Path(source_dir)) as tmp:
            try:
                summary = record_source_demos(demo_task, mesh_path=source.canonical.mesh_path, keypoints=keypoints,
                                              episodes=1, seed=s, out_dir=Path(tmp) / "episodes", point_cloud=False)
            except AffordGenError as exc:
                failures.append(f"seed {s}: {exc}")
                continue
            episode = summary["episodes"][0]
            if not (episode["success"] and episode["demo"]) or not usable_demo(Path(tmp) / "episodes" /
                                                                               Path(episode["demo"]).name):
                failures.append(f"seed {s}: {episode['failure'] or 'not annotated'}")
                continue
            name = Path(episode["demo"]).name
            out.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(tmp) / "episodes" / name, out / f".{name}.tmp")
            (out / f".{name}.tmp").replace(out / name)
            kept.append(out / name)
    if not kept:
        raise AffordGenError(f"{task_name}: the {demo_task} expert gave no usable demonstration in {tries} seeds on "
                             f"{source.canonical.key} ({'; '.join(failures[:3])})")
    return kept
