"""Throughput, memory and fidelity of the episodes stage, as markdown tables.

    .venv/bin/python benchmarks/episode_throughput.py \
        --source-demo storage/source_demos/knife-cut/demos/episode_0000.mcap \
        [--trajectories PARQUET] [--episodes 4] [--agreement-frames 8] [--pixel-stride 2]

- **Throughput** per stage on one core (the ray caster single-threaded, ``OMP_NUM_THREADS=1``): render (forward
  kinematics and ray casting), goal (the source frame's goal points moved), assemble (crop and farthest point
  sampling), of it sample (fpsample alone, ``assemble.farthest_indices``). Frames per second are given per CPU
  second of the process (``time.thread_time``, what one core does, whatever else the machine runs) and per wall
  second, at the episodes' ray grid (``--pixel-stride``, default ``RenderConfig.pixel_stride``) and at every pixel.
- **End to end**: episodes per minute of ``render_episodes`` (MCAP writing included), and its peak Python
  memory (``tracemalloc``) for 1 and for ``--episodes`` episodes: flat when it streams.
- **Fidelity** on the source demonstration's own recorded states: the ray caster against SAPIEN's camera (robot
  and object, goal moved out of sight; mean Chamfer), at every pixel and at the episodes' ray grid, and the
  synthesised episode of the source's own trajectory against the cloud the environment's camera recorded for it
  (the training/evaluation input gap), at both grids too.

The source demonstration must carry its camera clouds (``source_demos`` with ``episodes >= 1``); one recorded
without them (``affordgen generate``'s) gets them from SAPIEN first with ``--render-source-clouds`` (slow).
``--trajectories`` (default: the source's own trajectory) is a parquet whose source is that demonstration.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from affordgen_ops.demos import read_demo, write_demo
from affordgen_ops.episodes.assemble import assemble_frame, crop_mask, farthest_indices
from affordgen_ops.episodes.cousin import CousinRenderer
from affordgen_ops.episodes.goal_replay import GoalPoints
from affordgen_ops.episodes.reference import ReplayCamera, demo_asset, with_camera_clouds
from affordgen_ops.episodes.render import RenderConfig, render_episodes
from affordgen_ops.episodes.source_trajectory import write_demo_trajectory
from affordgen_ops.sim.camera import NUM_POINTS, SEGMENT_GOAL, SEGMENT_OBJECT, SEGMENT_ROBOT


def chamfer_mm(a: np.ndarray, b: np.ndarray) -> float:
    return 1e3 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()) / 2


def stage_throughput(demo, mesh: Path, frames: int, stride: int) -> dict[str, tuple[float, float]]:
    """(frames/s per CPU second, frames/s per wall second) of each stage over ``frames`` recorded states, casting
    every ``stride``-th pixel."""
    cousin = CousinRenderer(mesh, nthreads=1)
    goal = GoalPoints(demo.points, demo.point_segment, demo.goal_pose)
    steps = np.linspace(0, demo.num_steps - 1, frames).astype(int)
    cousin.view(demo.qpos[0], demo.object_pose[0], stride)  # warm
    cpu = dict.fromkeys(("render", "goal", "assemble", "sample"), 0.0)
    wall = dict(cpu)
    for t in steps:
        c0, w0 = time.thread_time(), time.perf_counter()
        view = cousin.view(demo.qpos[t], demo.object_pose[t], stride)
        c1, w1 = time.thread_time(), time.perf_counter()
        points = goal.at(int(t), demo.goal_pose[t])
        c2, w2 = time.thread_time(), time.perf_counter()
        assemble_frame(view, points, cousin.camera)
        c3, w3 = time.thread_time(), time.perf_counter()
        farthest_indices(np.concatenate([view.xyz, points]), NUM_POINTS)
        c4, w4 = time.thread_time(), time.perf_counter()
        for key, (dc, dw) in zip(cpu, ((c1 - c0, w1 - w0), (c2 - c1, w2 - w1), (c3 - c2, w3 - w2), (c4 - c3, w4 - w3)),
                                 strict=True):
            cpu[key] += dc
            wall[key] += dw
    out = {k: (frames / cpu[k], frames / wall[k]) for k in cpu}
    total_cpu = cpu["render"] + cpu["goal"] + cpu["assemble"]
    total_wall = wall["render"] + wall["goal"] + wall["assemble"]
    out["frame (render + goal + assemble)"] = (frames / total_cpu, frames / total_wall)
    return out


def end_to_end(demo, demo_path: Path, mesh: Path, episodes: int, work: Path,
               config: RenderConfig) -> list[tuple[int, float, float, int]]:
    """(episodes, episodes/min wall, peak traced MiB, frames) of ``render_episodes`` for 1 and ``episodes``."""
    rows = []
    for n in sorted({1, episodes}):
        parquet = write_demo_trajectory(demo, demo_path.name, f"bench_{n}", mesh, work / f"t{n}.parquet", episodes=n)
        tracemalloc.start()
        start = time.perf_counter()
        summary = render_episodes(demo.task, parquet, demo_path.parent, work / f"out_{n}", config)
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        rows.append((n, 60.0 * n / seconds, peak, summary.frames))
    return rows


def agreement(demo, demo_path: Path, mesh: Path, frames: int, strides: tuple[int, ...]) -> dict[tuple[str, int], list]:
    """Per segment, on recorded states: mean Chamfer (mm) of the ray caster casting every ``stride``-th pixel
    against SAPIEN's camera (every pixel; and SAPIEN's points of the same pixels only, ``_same``), and the point
    counts' ratio (ours times stride^2 over SAPIEN's)."""
    cousin = CousinRenderer(mesh)
    away = np.array([0.0, 0.0, -5.0, 1.0, 0.0, 0.0, 0.0])
    out: dict[tuple[str, int], list] = {(f"{name}{kind}", s): [] for name in ("robot", "object")
                                        for kind in ("", "_same", "_count_ratio") for s in strides}
    with ReplayCamera(demo.task, demo_asset(demo, demo_path), seed=int(demo.seed or 0)) as replay:
        for t in np.linspace(0, demo.num_steps - 1, frames).astype(int):
            replay.set_state(demo.qpos[t], demo.object_pose[t], away)
            xyz, seg = replay.raw()
            keep = crop_mask(xyz)
            u, v, _ = cousin.camera.project(xyz)  # SAPIEN's points lie on their pixels' centre rays
            col, row = np.floor(u).astype(int), np.floor(v).astype(int)
            for stride in strides:
                view = cousin.view(demo.qpos[t], demo.object_pose[t], stride)
                mine = crop_mask(view.xyz)
                cast = (col % stride == stride // 2) & (row % stride == stride // 2)  # the pixels it casts
                for name, label in (("robot", SEGMENT_ROBOT), ("object", SEGMENT_OBJECT)):
                    a, b = xyz[keep & (seg == label)], view.xyz[mine & (view.segment == label)]
                    if len(a) and len(b):
                        out[(name, stride)].append(chamfer_mm(a, b))
                        out[(f"{name}_same", stride)].append(chamfer_mm(xyz[keep & (seg == label) & cast], b))
                        out[(f"{name}_count_ratio", stride)].append(stride**2 * len(b) / len(a))
    return out


def training_gap(demo, episode_file: Path) -> dict[str, np.ndarray]:
    """Per frame: Chamfer (mm) of the synthesised 1024 points to the env camera's, and segment share gaps."""
    ours = read_demo(episode_file)
    chamfer = np.array([chamfer_mm(demo.points[t], ours.points[t]) for t in range(demo.num_steps)])
    shares = {name: np.array([np.mean(ours.point_segment[t] == s) - np.mean(demo.point_segment[t] == s)
                              for t in range(demo.num_steps)])
              for name, s in (("robot", SEGMENT_ROBOT), ("object", SEGMENT_OBJECT), ("goal", SEGMENT_GOAL))}
    return {"chamfer": chamfer, **shares}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source-demo", type=Path, required=True)
    parser.add_argument("--trajectories", type=Path, help="a parquet to time end to end (default: the source's own)")
    parser.add_argument("--frames", type=int, default=120, help="recorded states timed per stage")
    parser.add_argument("--episodes", type=int, default=4, help="episodes for the memory check")
    parser.add_argument("--agreement-frames", type=int, default=8)
    parser.add_argument("--render-source-clouds", action="store_true")
    parser.add_argument("--pixel-stride", type=int, default=RenderConfig.pixel_stride,
                        help="the episodes' ray grid (RenderConfig.pixel_stride); every pixel is measured too")
    args = parser.parse_args()

    demo = read_demo(args.source_demo)
    mesh = demo_asset(demo, args.source_demo).mesh_path
    strides = tuple(sorted({args.pixel_stride, 1}, reverse=True))
    config = RenderConfig(pixel_stride=args.pixel_stride)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        demo_path = args.source_demo
        if demo.points.ndim != 3 or demo.points.shape[1] == 0:
            if not args.render_source_clouds:
                raise SystemExit(f"{demo_path.name} has no camera clouds: pass --render-source-clouds")
            demo = with_camera_clouds(demo, demo_path)
            demo_path = write_demo(demo, work / "demos" / args.source_demo.name)
        print(f"machine: {platform.processor() or platform.machine()}, one core (ray caster nthreads=1); "
              f"source {args.source_demo.name} ({demo.task}, {demo.num_steps} steps)")
        for stride in strides:
            rates = stage_throughput(demo, mesh, args.frames, stride)
            print(f"\n| stage, pixel_stride={stride} | frames/s per core (CPU time) | frames/s (wall) |\n"
                  "| --- | ---: | ---: |")
            for name, (cpu, wall) in rates.items():
                print(f"| {name} | {cpu:.0f} | {wall:.0f} |")
        rows = end_to_end(demo, demo_path, mesh, args.episodes, work, config)
        print(f"\n| episodes (pixel_stride={args.pixel_stride}) | frames | episodes/min (wall, MCAP written) | "
              "peak traced memory (MiB) |\n| ---: | ---: | ---: | ---: |")
        for n, per_min, peak, frames in rows:
            print(f"| {n} | {frames} | {per_min:.1f} | {peak:.0f} |")
        agree = agreement(demo, demo_path, mesh, args.agreement_frames, strides)
        print("\n| ray caster vs SAPIEN camera | pixel_stride | mean Chamfer (mm) | max over frames (mm) | "
              "vs SAPIEN's same pixels: mean (max) | points x stride^2, ours / SAPIEN |\n"
              "| --- | ---: | ---: | ---: | ---: | ---: |")
        for stride in strides:
            for name in ("robot", "object"):
                values = np.asarray(agree[(name, stride)])
                same = np.asarray(agree[(f"{name}_same", stride)])
                ratio = np.asarray(agree[(f"{name}_count_ratio", stride)])
                print(f"| {name} ({len(values)} frames) | {stride} | {values.mean():.2f} | {values.max():.2f} | "
                      f"{same.mean():.2f} ({same.max():.2f}) | {ratio.mean():.3f} |")
        runs = [(f"pixel_stride={args.pixel_stride}, goal_draw=uniform", work / "out_1" / "episode_0000.mcap")]
        for name, other in ((f"pixel_stride={args.pixel_stride}, goal_draw=unoccluded",
                             dataclasses.replace(config, goal_draw="unoccluded")),
                            ("pixel_stride=1, goal_draw=uniform", dataclasses.replace(config, pixel_stride=1))):
            if other != config:
                summary = render_episodes(demo.task, work / "t1.parquet", demo_path.parent,
                                          work / f"out_{len(runs)}_other", other)
                runs.append((name, summary.files[0]))
        for name, episode in runs:
            gap = training_gap(read_demo(demo_path), episode)
            print(f"\n| synthesised vs env camera (1024 points, source's own trajectory), {name} | mean "
                  "| worst step |\n| --- | ---: | ---: |")
            print(f"| Chamfer (mm) | {gap['chamfer'].mean():.1f} | {gap['chamfer'].max():.1f} |")
            for part in ("robot", "object", "goal"):
                print(f"| {part} share of points, ours - camera | {gap[part].mean():+.3f} | "
                      f"{gap[part][np.argmax(np.abs(gap[part]))]:+.3f} |")


if __name__ == "__main__":
    main()
