"""Demonstration generation for one mesh: poses, planned trajectories, simulation checks, one parquet.

``generate_for_mesh`` is what the Dagster ``trajectories`` asset and ``affordgen generate`` call: for a
mesh of the task's category (canonical frame) with its affording and function points, it draws the
poses (``poses.sample_poses``), plans a trajectory per pose from the task's source demonstration(s)
(``plan.EpisodePlanner``; with several demonstrations, episode ``i`` replays demonstration ``i mod n``),
runs each in the simulator (``simcheck.execute``) and writes every step of every executed episode,
success or failure, to one parquet (``store``). A ``GenerationSession`` holds the task's environment
and planner so that many meshes reuse one (the environment takes seconds to build).

A task with several objects (shoe organizing: two shoes) replays each object's grasp-and-skill segment of
the source demonstration in turn (``source.prepare_sources``), every object at its own drawn pose
(``poses.sample_object_poses``), the others obstacles (``simcheck.run_objects_episode``,
``plan.EpisodePlanner.plan_objects``); the parquet gains the per-object columns of ``store.schema_for``.

Failures are kept apart, never dropped: ``ik`` (a waypoint without an inverse-kinematics solution),
``planning`` (no collision-free transition) or ``task`` (ran, but the task's success check failed).
The same seed gives the same poses, the same plans and -- the physics being deterministic on the CPU --
the same recorded states.

Speed (``GenerationConfig.fast`` and ``GenerationSession(fast=...)``, on by default; off runs the earlier
code path, which ``benchmarks/generation_throughput.py`` measures against). The session's
environment is built without a renderer (generation reads simulator state only, never pictures), and
once it is built the process's long-lived objects are moved out of the garbage collector's way
(``gc.freeze``): ManiSkill's scene rebuild, done before every episode, calls ``gc.collect()``, which
otherwise walks every object of torch, trimesh and the planner each time (0.2-1.3 s per episode). The
recorder reads contacts in one pass (``simcheck``), and the planned TCP poses are converted to
quaternions in one batch. The physics, plans and recorded states are unchanged.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.conventions import SYMMETRIES_ABOUT_Z, TASKS, TaskSpec, is_evaluation_seed
from affordgen_ops.errors import AffordGenError, MeshInputError
from affordgen_ops.experts.planning import PlanningConfig
from affordgen_ops.sim.scene import TablePose, matrix_to_pq
from affordgen_ops.trajectories import GENERATION_MODULES
from affordgen_ops.trajectories.plan import (
    FAILURE_REASONS,
    Episode,
    EpisodePlan,
    EpisodePlanner,
    PlanConfig,
    PlanError,
    fast_fk,
    grasp_slide_axis,
    grasp_turn,
)
from affordgen_ops.trajectories.poses import episode_seed, pose_coverage, sample_object_poses, sample_poses
from affordgen_ops.trajectories.source import SourceTrajectory, goal_reference, load_source, load_sources

#: Tasks that generation refuses, and why: better one clear line than trajectories that replay half a task.
#: (None today: shoe organizing, the one task of two objects, is generated object by object.)
NOT_GENERATED: dict[str, str] = {}


def check_generated(task: str) -> None:
    """Raise ``AffordGenError`` for a task generation cannot do yet (``NOT_GENERATED``)."""
    if task in NOT_GENERATED:
        raise AffordGenError(f"{task}: demonstrations are not generated for this task yet ({NOT_GENERATED[task]})")


@dataclass(frozen=True)
class GenerationConfig:
    """How trajectories are generated; ``poses`` and ``seed`` are the asset's configuration."""

    poses: int = 10
    seed: int = 0
    simulate: bool = True  #: run each trajectory in the simulator (off: plans only, for throughput)
    #: the speed-ups of the module docstring (off: the earlier code path, to measure them against)
    fast: bool = True
    plan: PlanConfig = field(default_factory=PlanConfig)
    #: the experts' planner settings, with the grasped object kept off the arm's own links
    planning: PlanningConfig = field(default_factory=lambda: PlanningConfig(check_arm_links=True))


@dataclass
class EpisodeOutcome:
    """One attempt: its pose, how it went, and where its time went."""

    episode: int
    episode_seed: int
    pose: TablePose
    source_demo: str
    success: bool | None  #: None when the simulator check was skipped and planning succeeded
    failure_reason: str  #: "" | "ik" | "planning" | "task"
    failure_detail: str
    steps: int = 0
    methods: dict[str, str] = field(default_factory=dict)  #: how each transition was found
    slowdown: dict[str, float] = field(default_factory=dict)  #: retiming of the replayed segments
    skill_turn_deg: float | None = None  #: the goal's symmetric turn the skill was replayed about
    grasp_turn_deg: float = 0.0  #: how far the grasp was turned to the new handle (``plan.grasp_turn``)
    metrics: dict[str, float] = field(default_factory=dict)  #: the task's success measurements
    timings_s: dict[str, float] = field(default_factory=dict)
    #: several objects only: every object's initial pose (``pose`` is the first's); empty for one object
    object_poses: list[TablePose] = field(default_factory=list)
    #: the keypoint verdict beside ``success`` (the physical one); None where no verdict was reached
    keypoint_success: bool | None = None
    keypoint_failure_detail: str = ""

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["pose"] = {"x": self.pose.x, "y": self.pose.y, "yaw_deg": self.pose.yaw_deg}
        if self.object_poses:
            out["object_poses"] = [{"x": p.x, "y": p.y, "yaw_deg": p.yaw_deg} for p in self.object_poses]
        else:
            del out["object_poses"]
        return out


@dataclass
class GenerationSummary:
    """What one mesh's generation gave (the asset's metadata, the CLI's JSON)."""

    task: str
    mesh: str
    seed: int
    attempts: int
    successes: int
    failures_by_reason: dict[str, int]
    seconds: float
    timings_s: dict[str, float]  #: per stage: setup, replay, ik, planning, fk, simulation, write
    simulated: bool
    episodes: list[EpisodeOutcome]
    out_parquet: Path | None = None
    pose_coverage: dict[str, float] = field(default_factory=dict)

    @property
    def yield_(self) -> float:
        """Successes over attempts (planned-without-failure over attempts when not simulated)."""
        return self.successes / self.attempts if self.attempts else 0.0

    def to_json(self, episodes: bool = False) -> dict[str, Any]:
        out = {"task": self.task, "mesh": self.mesh, "seed": self.seed, "attempts": self.attempts,
               "successes": self.successes, "yield": round(self.yield_, 4), "simulated": self.simulated,
               "failures_by_reason": dict(self.failures_by_reason), "seconds": round(self.seconds, 3),
               "verdict": "physical",
               "keypoint_successes": sum(1 for e in self.episodes if e.keypoint_success),
               "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
               "pose_coverage": {k: round(v, 3) for k, v in self.pose_coverage.items()},
               "out_parquet": str(self.out_parquet) if self.out_parquet else None}
        if episodes:
            out["episodes"] = [e.to_json() for e in self.episodes]
        return out


# --------------------------------------------------------------------------------------------
# The mesh as the simulator takes it
# --------------------------------------------------------------------------------------------


def target_asset(task: TaskSpec, mesh_path: Path, keypoints: Mapping[str, Sequence[float]], name: str = ""):
    """An ``ObjectAsset`` of a canonical mesh with (at least) the task's affording and function points.

    ``sim.assets.asset_from_canonical`` wants every keypoint of the category; generation has only the two
    the task names (a cross-category source gives no others), so the two are checked here instead: present,
    finite, and on the mesh's bounding box.
    """
    from affordgen_ops.meshes.io import load_mesh
    from affordgen_ops.sim.assets import KEYPOINT_BOX_MARGIN_M, ObjectAsset

    mesh_path = Path(mesh_path)
    mesh = load_mesh(mesh_path)
    points = {k: np.asarray(v, dtype=float) for k, v in keypoints.items()}
    lo, hi = mesh.bounds
    for key in (task.affording_point, task.function_point):
        if key not in points:
            have = ", ".join(points) or "none"
            raise MeshInputError(mesh_path, f"{task.name} needs the keypoint {key!r} (have: {have})")
        p = points[key]
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise MeshInputError(mesh_path, f"keypoint {key!r} must be three finite numbers")
        if np.any(p < lo - KEYPOINT_BOX_MARGIN_M) or np.any(p > hi + KEYPOINT_BOX_MARGIN_M):
            raise MeshInputError(mesh_path, f"keypoint {key!r} at {np.round(p, 3).tolist()} lies off the mesh")
    return ObjectAsset(task.category, mesh_path, points, name=name or mesh_path.parent.name or mesh_path.stem)


# --------------------------------------------------------------------------------------------
# A task's environment and planner, shared by the meshes generated in one process
# --------------------------------------------------------------------------------------------


class GenerationSession:
    """One task's simulator environment, arm planner and source trajectories, reused across meshes."""

    def __init__(self, task: str, demo_paths: Sequence[Path], planning: PlanningConfig | None = None,
                 fast: bool = True) -> None:
        if task not in TASKS:
            raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
        check_generated(task)
        if not demo_paths:
            raise AffordGenError(f"{task}: no source demonstration to replay")
        self.spec = TASKS[task]
        self.demo_paths = [Path(p) for p in demo_paths]
        self.planning = planning or PlanningConfig(check_arm_links=True)
        self.env = None
        self.arm = None
        self.fk = None
        self.sources: list[SourceTrajectory] = []  #: each demonstration's first (for one object: only) segment
        #: per demonstration, one segment per object in the order it handled them (``source.prepare_sources``)
        self.object_sources: list[list[SourceTrajectory]] = []
        self.num_objects = 1
        self.asset = None
        self.setup_s = 0.0
        #: no renderer, and the long-lived objects frozen out of the garbage collector (module docstring)
        self.fast = fast

    def use(self, asset) -> None:
        """Put ``asset`` into the scene (building the environment on first use)."""
        from affordgen_ops.sim import make_env
        from affordgen_ops.trajectories.arm import GenerationArmPlanner

        start = time.perf_counter()
        if self.env is None:
            self.env = make_env(self.spec.name, asset, **({"render_backend": "none"} if self.fast else {}))
            self.env.reset(seed=0)
            self.arm = GenerationArmPlanner(self.env, self.planning)
            self.fk = fast_fk(self.arm)
            self.num_objects = len(self.env.unwrapped.objects)
            if self.num_objects == 1:
                self.sources = [load_source(p, self.spec, self.fk) for p in self.demo_paths]
                self.object_sources = [[src] for src in self.sources]
            else:
                self.object_sources = [load_sources(p, self.spec, self.fk, self.num_objects)
                                       for p in self.demo_paths]
                self.sources = [parts[0] for parts in self.object_sources]
            if self.fast:
                # what exists now lives as long as the session; ManiSkill's gc.collect() per scene rebuild
                # then walks only what episodes create (a frozen object is never collected: none are garbage)
                gc.collect()
                gc.freeze()
        elif asset.identity != self.asset.identity:
            self.env.reset(seed=0, options={"object_asset": asset})
        self.asset = asset
        self.setup_s = time.perf_counter() - start

    def episode_planner(self, config: PlanConfig) -> EpisodePlanner:
        from affordgen_ops.experts.planning import actor_points, table_points
        from affordgen_ops.sim.convex import convex_parts
        from affordgen_ops.sim.scene import REST_QPOS

        u = self.env.unwrapped
        static = np.vstack([table_points(), actor_points(u.goal)])
        hulls = convex_parts(self.asset.mesh_path, self.asset.decomposition)[1]
        return EpisodePlanner(self.arm, static, hulls, REST_QPOS.copy(), config,
                              goal_symmetry=SYMMETRIES_ABOUT_Z[self.spec.goal_category])

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
            if self.fast:
                gc.unfreeze()  # what the session froze may be garbage now

    def __enter__(self) -> GenerationSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def demos_of(source_dir: Path) -> list[Path]:
    """The task's usable source demonstrations in ``source_dir`` (``task_source.source_demo_paths``,
    successful and annotated), or an error."""
    from affordgen_ops.task_source import DEMOS_DIR, source_demo_paths
    from affordgen_ops.trajectories.source import usable_demo

    paths = [p for p in source_demo_paths(Path(source_dir)) if usable_demo(p)]
    if not paths:
        raise AffordGenError(f"{Path(source_dir) / DEMOS_DIR}: no successful, annotated source demonstration "
                             "(*.mcap) to replay")
    return paths


# --------------------------------------------------------------------------------------------
# Generation
# --------------------------------------------------------------------------------------------


def generate_for_mesh(
    task: str,
    source: Path | Sequence[Path] | GenerationSession,
    target_mesh_path: Path,
    target_keypoints: Mapping[str, Sequence[float]],
    poses: int,
    seed: int,
    out_parquet: Path | None,
    *,
    mesh_name: str = "",
    config: GenerationConfig | None = None,
    progress: Callable[[int, int, EpisodeOutcome], None] | None = None,
    check_keypoints: Mapping[str, Sequence[float]] | None = None,
) -> GenerationSummary:
    """Generate ``poses`` trajectories of ``task`` on one mesh and write them to ``out_parquet``.

    ``source`` is the task's source folder (``<storage>/source_demos/<task>``, its ``demos/*.mcap`` are
    replayed), a list of demonstration files, or a ``GenerationSession`` to reuse. The mesh is a
    canonical-frame file of the task's category; ``target_keypoints`` are canonical, under the task's
    names (``TASKS[task].affording_point`` / ``function_point``). ``out_parquet`` None writes nothing.

    The trajectories are planned from ``target_keypoints``; the simulator's success check reads the
    mesh's points too (where the spout is, how large the handle's hole), from ``check_keypoints`` when
    given -- the benchmark passes the mesh's ground truth, so that planning with wrong points cannot
    also make the check lenient -- else from ``target_keypoints``, all the pipeline knows.
    """
    base = config or GenerationConfig()
    config = GenerationConfig(poses=poses, seed=seed, simulate=base.simulate, fast=base.fast, plan=base.plan,
                              planning=base.planning)
    if poses < 1:
        raise AffordGenError(f"poses must be at least 1, not {poses}")
    if is_evaluation_seed(seed) or seed < 0:
        raise AffordGenError(f"seed {seed}: generation seeds lie in [0, 2**40); the rest are evaluation's")
    spec = TASKS.get(task)
    if spec is None:
        raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    check_generated(task)
    start = time.perf_counter()
    own_session = not isinstance(source, GenerationSession)
    if own_session:
        paths = demos_of(Path(source)) if isinstance(source, (str, Path)) else [Path(p) for p in source]
        session = GenerationSession(task, paths, config.planning, fast=config.fast)
    else:
        session = source
        if session.spec.name != task:
            raise AffordGenError(f"the session is for {session.spec.name}, not {task}")
    planned = {k: np.asarray(v, dtype=float) for k, v in target_keypoints.items()}
    for key in (spec.affording_point, spec.function_point):
        if key not in planned or planned[key].shape != (3,) or not np.all(np.isfinite(planned[key])):
            raise MeshInputError(Path(target_mesh_path), f"{task} needs the keypoint {key!r} as three finite numbers")
    asset = target_asset(spec, Path(target_mesh_path), check_keypoints or target_keypoints, mesh_name)
    mesh = mesh_name or asset.name
    try:
        session.use(asset)
        generate = _generate if session.num_objects == 1 else _generate_objects
        summary, rows = generate(session, spec, asset, planned, mesh, config, progress)
        summary.timings_s["setup_s"] = session.setup_s
        if out_parquet is not None:
            t0 = time.perf_counter()
            _write(summary, rows, out_parquet, config, asset, planned, session.num_objects)
            summary.timings_s["write_s"] = time.perf_counter() - t0
            summary.out_parquet = Path(out_parquet)
    finally:
        if own_session:
            session.close()
    summary.seconds = time.perf_counter() - start
    return summary


def _generate(session: GenerationSession, spec: TaskSpec, asset, planned: dict[str, np.ndarray], mesh: str,
              config: GenerationConfig, progress) -> tuple[GenerationSummary, list]:
    from affordgen_ops.trajectories.regrasp import run_with_regrasp
    from affordgen_ops.trajectories.store import EpisodeRows

    u = session.env.unwrapped
    run = _MeshRun.start(session, spec, asset, planned, config)
    planner, lead = run.planner, run.lead
    region = u._object_regions()[0]
    poses = sample_poses(region, config.poses, config.seed, mesh)
    goal = u.goal_matrix() @ goal_reference(spec.name)
    for i, pose in enumerate(poses):
        ep_seed = episode_seed(config.seed, mesh, i)
        k = i % len(session.sources)
        src = session.sources[k]
        adjust, slide = run.adjustments.of(k, src)
        outcome = EpisodeOutcome(i, ep_seed, pose, src.path.name, None, "", "")
        outcome.grasp_turn_deg = _turn_deg(adjust)
        episode = Episode(src, run.affording_point, run.function_point, pose.matrix(0.0), goal, adjust, slide,
                          pour_tilt_deg=run.pour_tilt_deg)
        segments, actions, observed = _execute(
            config, planner, outcome, run.totals, pose.matrix(0.0), lead,
            simulate=partial(run_with_regrasp, session.env, planner, episode, pose, ep_seed, lead,
                             fast=config.fast),
            plan=partial(planner.plan, episode, ep_seed))
        row = None
        if segments:
            executed, qpos, planned_ee = _planned_states(session, segments, pose.matrix(0.0), planner.dt, outcome,
                                                         run.totals, config.fast)
            row = EpisodeRows(i, ep_seed, (pose.x, pose.y, pose.yaw_deg), src.path.name,
                              executed.segment_names(), qpos, executed.gripper(), planned_ee, actions, observed,
                              outcome.success, outcome.failure_reason, outcome.failure_detail,
                              keypoint_success=outcome.keypoint_success,
                              keypoint_failure_detail=outcome.keypoint_failure_detail)
        run.record(outcome, row, len(poses), progress)
    return _summary(spec, mesh, config, run.outcomes, run.totals, pose_coverage(region, poses)), run.rows


def _generate_objects(session: GenerationSession, spec: TaskSpec, asset, planned: dict[str, np.ndarray],
                      mesh: str, config: GenerationConfig, progress) -> tuple[GenerationSummary, list]:
    """``_generate`` for a task of several objects: per episode every object's pose, and each object's
    segment of the source replayed in turn (``run_objects_episode`` / ``plan_objects``).

    Each object of an episode is an ``Episode`` of its own -- its source segment, its drawn pose ``T'``,
    the goal's place for it (``goal_reference(task, i)``), the grasp's turn and slide axis of its segment --
    so the single-object replay, IK, transitions and closed-loop grip apply to it unchanged.
    """
    from affordgen_ops.trajectories.simcheck import run_objects_episode
    from affordgen_ops.trajectories.store import EpisodeRows

    u = session.env.unwrapped
    run = _MeshRun.start(session, spec, asset, planned, config)
    planner, lead = run.planner, run.lead
    regions = u._object_regions()
    episodes_poses = sample_object_poses(regions, config.poses, config.seed, mesh, u.poses_apart)
    goal_world = u.goal_matrix()
    goals = [goal_world @ goal_reference(spec.name, i) for i in range(session.num_objects)]
    for e, poses in enumerate(episodes_poses):
        ep_seed = episode_seed(config.seed, mesh, e)
        k = e % len(session.object_sources)
        parts = session.object_sources[k]
        episodes = []
        for n, src in enumerate(parts):
            adjust, slide = run.adjustments.of((k, n), src)
            i = src.object_index
            episodes.append(Episode(src, run.affording_point, run.function_point, poses[i].matrix(0.0), goals[i],
                                    adjust, slide))
        outcome = EpisodeOutcome(e, ep_seed, poses[0], parts[0].path.name, None, "", "", object_poses=list(poses))
        outcome.grasp_turn_deg = _turn_deg(episodes[0].grasp_adjust)
        segments, actions, observed = _execute(
            config, planner, outcome, run.totals, poses[0].matrix(0.0), lead,
            simulate=partial(run_objects_episode, session.env, planner, episodes, poses, ep_seed, lead,
                             fast=config.fast),
            plan=partial(planner.plan_objects, episodes, ep_seed))
        row = None
        if segments:
            executed, qpos, planned_ee = _planned_states(session, segments, poses[0].matrix(0.0), planner.dt,
                                                         outcome, run.totals, config.fast)
            index = np.concatenate([np.full(len(s.qpos), i, np.int8)
                                    for s, i in zip(segments, _segment_objects(segments), strict=True)])
            row = EpisodeRows(e, ep_seed, (poses[0].x, poses[0].y, poses[0].yaw_deg), parts[0].path.name,
                              executed.segment_names(), qpos, executed.gripper(), planned_ee, actions, observed,
                              outcome.success, outcome.failure_reason, outcome.failure_detail, index,
                              [(p.x, p.y, p.yaw_deg) for p in poses[1:]], outcome.keypoint_success,
                              outcome.keypoint_failure_detail)
        run.record(outcome, row, len(episodes_poses), progress)
    coverage = pose_coverage(regions[0], [p[0] for p in episodes_poses])
    for j in range(1, len(regions)):
        coverage.update({f"object_{j}_{a}": v for a, v in
                         pose_coverage(regions[j], [p[j] for p in episodes_poses]).items()})
    return _summary(spec, mesh, config, run.outcomes, run.totals, coverage), run.rows


@dataclass
class _MeshRun:
    """What every attempt on one mesh shares (planner, tracking lead, the mesh's points, the grasp
    adjustments) and what the attempts collect (timing totals, outcomes, parquet rows)."""

    planner: EpisodePlanner
    lead: float  #: the drive's tracking lag, s, that plans lead by (0 without ``track_lead``)
    affording_point: np.ndarray
    function_point: np.ndarray
    adjustments: _GraspAdjustments
    #: a pour's tilt to empty this mesh's vessel (``Episode.pour_tilt_deg``); None: the task pours nothing
    pour_tilt_deg: float | None = None
    totals: dict[str, float] = field(default_factory=lambda: dict.fromkeys(
        ("planning_s", "ik_s", "transition_s", "fk_s", "simulation_s"), 0.0))
    outcomes: list[EpisodeOutcome] = field(default_factory=list)
    rows: list = field(default_factory=list)  #: ``store.EpisodeRows`` of the attempts that made segments

    @classmethod
    def start(cls, session: GenerationSession, spec: TaskSpec, asset, planned: dict[str, np.ndarray],
              config: GenerationConfig) -> _MeshRun:
        from affordgen_ops.trajectories.simcheck import drive_lag_s

        aff, fun = planned[spec.affording_point], planned[spec.function_point]
        return cls(session.episode_planner(config.plan),
                   drive_lag_s(session.env) if config.plan.track_lead else 0.0,
                   aff, fun, _GraspAdjustments(config.plan, asset, aff),
                   session.env.unwrapped.pour_tilt_deg(fun, config.plan.max_pour_tilt_deg))

    def record(self, outcome: EpisodeOutcome, row, total: int, progress) -> None:
        """Keep one attempt's outcome (and its rows, None when it made no segments); report progress."""
        if row is not None:
            self.rows.append(row)
        self.outcomes.append(outcome)
        if progress:
            progress(outcome.episode, total, outcome)


class _GraspAdjustments:
    """Each source segment's grasp turn (``grasp_turn``) and slide axis (``grasp_slide_axis``) onto the new
    mesh, computed once per segment: they sample both surfaces, and every pose replaying it shares them."""

    def __init__(self, plan: PlanConfig, asset, affording_point: np.ndarray) -> None:
        self.plan = plan
        self.affording_point = affording_point
        self.target_mesh = asset.load_mesh() if (plan.adapt_grasp or plan.slide_grasp) else None
        self._made: dict[Any, tuple[np.ndarray, np.ndarray]] = {}

    def of(self, key: Any, src: SourceTrajectory) -> tuple[np.ndarray, np.ndarray]:
        if key not in self._made:
            aff = self.affording_point
            source_mesh = src.load_mesh() if self.plan.adapt_grasp else None  # None: the demo names no mesh
            adjust = np.eye(4) if source_mesh is None else \
                grasp_turn(source_mesh, src.affording_point, self.target_mesh, aff, src.approach())
            slide = grasp_slide_axis(self.target_mesh, aff, src.approach()) if self.plan.slide_grasp \
                else np.zeros(3)
            self._made[key] = (adjust, slide)
        return self._made[key]


def _execute(config: GenerationConfig, planner: EpisodePlanner, outcome: EpisodeOutcome, totals: dict[str, float],
             start_pose: np.ndarray, lead: float, simulate: Callable, plan: Callable) -> tuple[list, Any, Any]:
    """Run one attempt in the simulator (``simulate()``, an ``Execution``) or plan it only (``plan()``, an
    ``EpisodePlan``), record its result, timings and how its segments were made in ``outcome`` and
    ``totals``, and return its segments, the actions sent (or that would be) and what the simulator saw."""
    if config.simulate:
        run = simulate()
        totals["simulation_s"] += run.simulation_s
        totals["planning_s"] += run.planning_s
        outcome.timings_s = {"planning_s": run.planning_s, **run.planner_timings, "simulation_s": run.simulation_s}
        outcome.success = run.success
        outcome.failure_reason, outcome.failure_detail = run.failure_reason, run.detail
        outcome.metrics = run.metrics
        outcome.keypoint_success = run.keypoint_success
        outcome.keypoint_failure_detail = ", ".join(k for k, v in run.keypoint_checks.items() if not v)
        segments, actions, observed = run.segments, run.actions, run.observed
    else:
        t0 = time.perf_counter()
        try:
            segments = plan().segments
        except PlanError as failure:
            outcome.success, outcome.failure_reason, outcome.failure_detail = False, failure.reason, failure.detail
            segments = []
        outcome.timings_s = {"planning_s": time.perf_counter() - t0, **planner.timings}
        totals["planning_s"] += outcome.timings_s["planning_s"]
        actions = EpisodePlan(segments, start_pose, planner.dt).actions(lead) if segments else None
        observed = None
    for key in ("ik_s", "transition_s"):
        totals[key] += outcome.timings_s.get(key, 0.0)
    outcome.methods = {s.name: s.method for s in segments if s.name.startswith("transition")}
    outcome.slowdown = {s.name: round(s.slowdown, 3) for s in segments if s.method == "replay"}
    outcome.skill_turn_deg = next((s.turn_deg for s in segments if s.name.startswith("skill")), None)
    return segments, actions, observed


def _planned_states(session: GenerationSession, segments: list, start_pose: np.ndarray, dt: float,
                    outcome: EpisodeOutcome, totals: dict[str, float],
                    fast: bool = True) -> tuple[EpisodePlan, np.ndarray, np.ndarray]:
    """The executed segments as one plan, its joint path and the TCP poses of it (forward kinematics;
    ``fast``: the rotations turned into quaternions in one batch, the same values as one by one)."""
    executed = EpisodePlan(segments, start_pose, dt)
    t0 = time.perf_counter()
    qpos = executed.qpos()
    if fast:
        planned_ee = _poses7(np.stack([session.fk(q) for q in qpos]))
    else:
        planned_ee = np.stack([np.concatenate(matrix_to_pq(session.fk(q))) for q in qpos])
    totals["fk_s"] += time.perf_counter() - t0
    outcome.steps = len(qpos)
    return executed, qpos, planned_ee


def _poses7(matrices: np.ndarray) -> np.ndarray:
    """(N, 7) position + (w, x, y, z) quaternion of (N, 4, 4) poses: ``matrix_to_pq`` for many at once."""
    from scipy.spatial.transform import Rotation

    quats = Rotation.from_matrix(matrices[:, :3, :3]).as_quat(scalar_first=True)
    return np.hstack([matrices[:, :3, 3], quats])


def _summary(spec: TaskSpec, mesh: str, config: GenerationConfig, outcomes: list[EpisodeOutcome],
             totals: dict[str, float], coverage: dict[str, float]) -> GenerationSummary:
    failures = dict.fromkeys(FAILURE_REASONS, 0)
    for o in outcomes:
        if o.failure_reason:
            failures[o.failure_reason] += 1
    successes = sum(1 for o in outcomes if (o.success if config.simulate else not o.failure_reason))
    return GenerationSummary(spec.name, mesh, config.seed, len(outcomes), successes, failures, 0.0, totals,
                             config.simulate, outcomes, pose_coverage=coverage)


def _segment_objects(segments: list) -> list[int]:
    """The object each segment of a several-object trajectory handles: ``grasp_{i}`` / ``skill_{i}`` name it;
    a transition leads to the next replayed segment's object (the last one's, where the run ended after it)."""
    out: list[int | None] = [None if s.name.startswith("transition") else int(s.name.rsplit("_", 1)[1])
                             for s in segments]
    following = next((i for i in reversed(out) if i is not None), 0)
    for n in range(len(out) - 1, -1, -1):
        if out[n] is None:
            out[n] = following
        following = out[n]
    return [int(i) for i in out]


def _turn_deg(adjust: np.ndarray) -> float:
    """The angle (degrees) of a grasp's turn (``grasp_turn``): about z when its axis is vertical, else its
    rotation angle."""
    if np.allclose(adjust[2, :3], [0, 0, 1]):
        return round(float(np.degrees(np.arctan2(adjust[1, 0], adjust[0, 0]))), 1)
    return round(float(np.degrees(np.arccos(np.clip((np.trace(adjust[:3, :3]) - 1) / 2, -1, 1)))), 1)


def _write(summary: GenerationSummary, rows: list, out_parquet: Path, config: GenerationConfig, asset,
           planned: dict[str, np.ndarray], num_objects: int = 1) -> None:
    from affordgen_ops.trajectories.store import write_trajectories
    from affordgen_ops.versioning import code_version

    metadata = {
        "version": code_version(*GENERATION_MODULES),
        "task": summary.task, "mesh": summary.mesh, "seed": config.seed, "poses": config.poses,
        "mesh_file": str(asset.mesh_path), "mesh_identity": asset.identity,
        "keypoints": {k: np.asarray(v, dtype=float).tolist() for k, v in planned.items()},
        "check_keypoints": {k: np.asarray(v, dtype=float).tolist() for k, v in asset.keypoints.items()},
        "plan_config": asdict(config.plan), "simulated": config.simulate,
        "summary": summary.to_json(), "episodes": [e.to_json() for e in summary.episodes],
    }
    write_trajectories(Path(out_parquet), summary.task, summary.mesh, config.seed, rows, metadata, num_objects)
