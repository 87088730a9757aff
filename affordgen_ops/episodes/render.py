"""The episodes stage: every successful trajectory of one (task, mesh) file becomes a point-cloud episode.

Per control step: the robot and the new mesh rendered from the recorded states (``cousin``), the goal's
points from the source demonstration (``goal_replay``), assembled and sampled to 1024 points
(``assemble``). Per partition, written atomically into one folder: ``episode_<n>.mcap`` per episode
(``record``), ``episodes.json`` (provenance: the source demonstration and its hash, the mesh key and
content hash, pose, seeds, keypoints, the goal frames shown, code version) and ``frame.png``. Episodes are
streamed one at a time: memory does not grow with their number.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.conventions import TASKS
from affordgen_ops.demos import Demo, read_demo, write_demo
from affordgen_ops.episodes.assemble import assemble_frame
from affordgen_ops.episodes.cousin import CousinRenderer
from affordgen_ops.episodes.folder import PICTURE_NAME, RECORD_NAME, check_output_dir, read_record
from affordgen_ops.episodes.goal_replay import GoalPoints, source_frame_indices
from affordgen_ops.episodes.record import EPISODES_VERSION, RECORD_SCHEMA, episode_demo, write_episode
from affordgen_ops.episodes.trajectory import TrajectoryEpisode, iter_episodes
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.camera import NUM_POINTS
from affordgen_ops.storage import atomic_directory, sha256_file
from affordgen_ops.trajectories.store import read_metadata

__all__ = ["PICTURE_NAME", "RECORD_NAME", "RenderConfig", "RenderSummary", "read_record", "render_episodes"]

RENDERED_SOURCES = "source_demos"


@dataclass(frozen=True)
class RenderConfig:
    """``include_failures`` renders failed trajectories too (marked ``success: false``); ``occlude_goal``
    drops goal points hidden behind the rendered robot or object; ``seed`` seeds the goal-frame draws;
    ``render_source_clouds`` gives a source demonstration recorded without clouds its camera clouds by
    replaying its states in SAPIEN (``reference.with_camera_clouds``) instead of failing."""

    include_failures: bool = False
    occlude_goal: bool = True
    num_points: int = NUM_POINTS
    nthreads: int = 1
    seed: int = 0
    render_source_clouds: bool = False
    #: The ray caster casts every ``pixel_stride``-th pixel of the camera in each direction (1: all of them).
    #: 2 by default: a frame is 1024 farthest points of ~1,600 cast robot and object points instead of ~6,300,
    #: three times faster, the same statistics (docs/episodes.md, "Throughput and memory").
    pixel_stride: int = 2
    #: "uniform" (the paper): the outside-skill goal frame drawn from every source frame outside its skill
    #: segments that shows the goal; "unoccluded": only from those showing at least the median number of goal
    #: points there (frames where the source's own arm hides part of the goal are left out).
    goal_draw: str = "uniform"


GOAL_DRAWS = ("uniform", "unoccluded")


@dataclass
class RenderSummary:
    task: str
    mesh: str
    out_dir: Path
    episodes: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0
    seconds: float = 0.0
    timings_s: dict[str, float] = field(default_factory=lambda: {"render_s": 0.0, "goal_s": 0.0,
                                                                  "assemble_s": 0.0, "write_s": 0.0})
    picture: bytes | None = None

    @property
    def frames_per_s(self) -> float:
        busy = sum(self.timings_s[k] for k in ("render_s", "goal_s", "assemble_s"))
        return self.frames / busy if busy > 0 else 0.0

    @property
    def files(self) -> list[Path]:
        return [self.out_dir / e["file"] for e in self.episodes]


@dataclass
class _Source:
    path: Path
    sha256: str
    demo: Demo
    goal: GoalPoints
    skill_spans: list[tuple[int, int]]
    clouds: str  #: "recorded" or "rendered"


def _load_source(path: Path, config: RenderConfig, rendered_dir: Path) -> _Source:
    if not path.is_file():
        raise AffordGenError(f"{path.name}: the trajectories' source demonstration is not in {path.parent}")
    demo = read_demo(path)
    clouds = "recorded"
    if demo.points.ndim != 3 or demo.points.shape[1] == 0:
        if not config.render_source_clouds:
            raise AffordGenError(
                f"{path.name}: the source demonstration has no camera cloud (record it with point clouds: "
                "source_demos with episodes >= 1; or render them from its states: --render-source-clouds)")
        from affordgen_ops.episodes.reference import with_camera_clouds

        demo = with_camera_clouds(demo, path)
        rendered_dir.mkdir(parents=True, exist_ok=True)
        write_demo(demo, rendered_dir / path.name)
        clouds = "rendered"
    if demo.annotations is None or not demo.annotations.segments:
        raise AffordGenError(f"{path.name}: the source demonstration has no skill segment annotation")
    segments = sorted(demo.annotations.segments, key=lambda s: s.object_index)
    goal = GoalPoints(demo.points, demo.point_segment, demo.goal_pose, name=path.name)
    return _Source(path, sha256_file(path), demo, goal, [(s.skill_start, s.skill_end) for s in segments], clouds)


def _drawable(source: _Source, goal_draw: str) -> np.ndarray:
    """The source frames the outside-skill goal frame may be drawn from (``RenderConfig.goal_draw``)."""
    counts = source.goal.counts
    shows = counts > 0
    if goal_draw == "uniform":
        return shows
    outside = np.ones(len(counts), dtype=bool)
    for start, end in source.skill_spans:
        outside[start:end] = False
    pool = counts[outside & shows]
    return shows & (counts >= (np.median(pool) if len(pool) else 0))


def render_episode(
    episode: TrajectoryEpisode, source: _Source, cousin: CousinRenderer, config: RenderConfig,
    timings: dict[str, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The episode's assembled clouds (T, N, 3), labels (T, N) and the source frame shown at each step."""
    rng = np.random.default_rng([int(config.seed), int(episode.episode_seed) & 0xFFFFFFFF])
    frames = source_frame_indices(episode.num_steps, episode.skill_spans(), source.skill_spans,
                                  source.goal.num_frames, rng, drawable=_drawable(source, config.goal_draw))
    points = np.empty((episode.num_steps, config.num_points, 3), np.float32)
    labels = np.empty((episode.num_steps, config.num_points), np.uint8)
    for t in range(episode.num_steps):
        t0 = time.perf_counter()
        view = cousin.view(episode.qpos[t], episode.object_pose[t], config.pixel_stride)
        t1 = time.perf_counter()
        goal = source.goal.at(int(frames[t]), episode.goal_pose[t])
        t2 = time.perf_counter()
        try:
            points[t], labels[t] = assemble_frame(view, goal, cousin.camera, config.num_points,
                                                  occlude_goal=config.occlude_goal)
        except AffordGenError as exc:
            raise AffordGenError(f"episode {episode.episode} step {t}: {exc}") from None
        t3 = time.perf_counter()
        timings["render_s"] += t1 - t0
        timings["goal_s"] += t2 - t1
        timings["assemble_s"] += t3 - t2
    return points, labels, frames


def render_episodes(
    task: str, parquet: Path | str, source_dir: Path | str, out_dir: Path | str,
    config: RenderConfig = RenderConfig(), mesh_file: Path | str | None = None, mesh_content_hash: str | None = None,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
) -> RenderSummary:
    """Render every successful trajectory of ``parquet`` into ``out_dir`` (the whole folder, or nothing).

    ``source_dir`` holds the source demonstrations the file names (``source_demo``); ``mesh_file`` is the
    canonical mesh the trajectories were simulated with (default: the file's own ``mesh_file`` record).
    """
    if task not in TASKS:
        raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    if config.pixel_stride < 1:
        raise AffordGenError(f"pixel_stride must be at least 1, not {config.pixel_stride}")
    if config.goal_draw not in GOAL_DRAWS:
        raise AffordGenError(f"goal_draw must be one of {', '.join(GOAL_DRAWS)}, not {config.goal_draw!r}")
    parquet, source_dir, out_dir = Path(parquet), Path(source_dir), Path(out_dir)
    meta = read_metadata(parquet)
    if meta.get("task") != task:
        raise AffordGenError(f"{parquet.name}: trajectories of {meta.get('task')!r}, not {task}")
    mesh_path = Path(mesh_file) if mesh_file is not None else Path(str(meta.get("mesh_file", "")))
    if not mesh_path.is_file():
        raise AffordGenError(f"{parquet.name}: its mesh {str(mesh_path)!r} is not there (give the canonical mesh)")
    keypoints = {k: list(map(float, v)) for k, v in meta.get("keypoints", {}).items()}
    mesh_key = str(meta.get("mesh", mesh_path.stem))
    mesh_record = {"path": str(mesh_path), "name": mesh_key, "identity": meta.get("mesh_identity", ""),
                   "category": TASKS[task].category, "keypoints": keypoints}
    content_hash = mesh_content_hash or sha256_file(mesh_path)
    check_output_dir(out_dir)
    start = time.perf_counter()
    summary = RenderSummary(task, mesh_key, out_dir)
    cousin = CousinRenderer(mesh_path, nthreads=config.nthreads)
    sources: dict[str, _Source] = {}
    with atomic_directory(out_dir) as tmp:
        for episode in iter_episodes(parquet, successes_only=not config.include_failures):
            name = Path(episode.source_demo).name
            if name not in sources:
                sources[name] = _load_source(source_dir / name, config, tmp / RENDERED_SOURCES)
            source = sources[name]
            points, labels, frames = render_episode(episode, source, cousin, config, summary.timings_s)
            t0 = time.perf_counter()
            file_name = f"episode_{episode.episode:04d}.mcap"
            record = _provenance(episode, source, file_name, mesh_key, mesh_path, content_hash, keypoints, frames,
                                 config)
            demo = episode_demo(episode, points, labels, source.demo.control_freq, source.demo.joint_names,
                                mesh_record, keypoints, {"provenance": record})
            write_episode(tmp / file_name, demo)
            record["sha256"] = sha256_file(tmp / file_name)
            summary.timings_s["write_s"] += time.perf_counter() - t0
            summary.episodes.append(record)
            summary.frames += episode.num_steps
            if summary.picture is None:
                summary.picture = _picture(episode, points, labels)
            if progress is not None:
                progress(len(summary.episodes), record)
        summary.seconds = time.perf_counter() - start
        record = {
            "schema": RECORD_SCHEMA, "version": EPISODES_VERSION, "task": task, "mesh": mesh_key,
            "mesh_file": str(mesh_path), "mesh_content_hash": content_hash, "trajectories": str(parquet),
            "trajectories_sha256": sha256_file(parquet), "config": asdict(config), "frames": summary.frames,
            "num_points": config.num_points, "seconds": round(summary.seconds, 3),
            "frames_per_s": round(summary.frames_per_s, 1),
            "timings_s": {k: round(v, 3) for k, v in summary.timings_s.items()}, "episodes": summary.episodes,
        }
        (tmp / RECORD_NAME).write_text(json.dumps(record, indent=1) + "\n")
        if summary.picture is not None:
            (tmp / PICTURE_NAME).write_bytes(summary.picture)
    return summary


def _provenance(episode: TrajectoryEpisode, source: _Source, file_name: str, mesh_key: str, mesh_path: Path,
                content_hash: str, keypoints: dict, frames: np.ndarray, config: RenderConfig) -> dict[str, Any]:
    spans = episode.skill_spans()
    outside = [t for t in range(episode.num_steps) if not any(s <= t < e for s, e in spans)]
    return {
        "file": file_name, "episode": episode.episode, "frames": episode.num_steps, "success": episode.success,
        "seed": episode.seed, "episode_seed": episode.episode_seed,
        "pose": {"x": episode.pose[0], "y": episode.pose[1], "yaw_deg": episode.pose[2]},
        "mesh": {"key": mesh_key, "file": str(mesh_path), "content_hash": content_hash},
        "keypoints": keypoints,
        "source_demo": {"file": str(source.path), "sha256": source.sha256, "clouds": source.clouds},
        "goal_frames": {"outside_skill": int(frames[outside[0]]) if outside else None,
                        "skill": [[int(frames[s]), int(frames[e - 1])] for s, e in spans],
                        "skill_spans": [list(s) for s in spans], "source_skill_spans": [list(s) for s in
                                                                                         source.skill_spans]},
        "goal_seed": [int(config.seed), int(episode.episode_seed)], "version": EPISODES_VERSION,
    }


def _picture(episode: TrajectoryEpisode, points: np.ndarray, labels: np.ndarray) -> bytes:
    from affordgen_ops.episodes.picture import frame_png

    spans = episode.skill_spans()
    t = (spans[0][0] + spans[0][1]) // 2 if spans else episode.num_steps // 2
    return frame_png(points[t], labels[t], f"{episode.task} {episode.mesh} episode {episode.episode} step {t}")
