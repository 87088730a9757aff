"""SAPIEN's own camera on recorded states: the reference the ray caster is checked against, and the way to
give a source demonstration recorded without point clouds (``affordgen generate`` records none) its
camera clouds.

A recorded state is replayed, not simulated: the robot's joint positions, the objects' and the goal's
poses are set, and the task environment's front camera renders them (the software Vulkan device here:
about 70 ms a frame).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from affordgen_ops.demos import Demo
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim import camera as cam


def demo_asset(demo: Demo, demo_path: Path | str):
    """The ``ObjectAsset`` a demonstration was recorded on (its ``mesh`` record)."""
    from affordgen_ops.sim.assets import asset_from_canonical
    from affordgen_ops.trajectories.source import recorded_path

    path = recorded_path(Path(demo_path), str(demo.mesh.get("path", "")))
    if not Path(path).is_file():
        raise AffordGenError(f"{Path(demo_path).name}: its mesh {demo.mesh.get('path')!r} is not there")
    keypoints = {k: np.asarray(v, float) for k, v in demo.mesh.get("keypoints", {}).items()}
    return asset_from_canonical(Path(path), demo.mesh.get("category") or _category(demo.task), keypoints,
                                name=demo.mesh.get("name", ""))


def _category(task: str) -> str:
    from affordgen_ops.conventions import TASKS

    return TASKS[task].category


class ReplayCamera:
    """A task environment whose scene is set to recorded states and seen by its front camera."""

    def __init__(self, task: str, object_asset, seed: int = 0) -> None:
        from affordgen_ops.sim import make_env

        self.env = make_env(task, object_asset)
        self.env.reset(seed=seed)
        self.u = self.env.unwrapped

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> ReplayCamera:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_state(self, qpos: np.ndarray, object_poses: np.ndarray, goal_pose: np.ndarray | None) -> None:
        import sapien
        import torch
        from mani_skill.utils.structs.pose import Pose

        self.u.agent.robot.set_qpos(torch.as_tensor(np.asarray(qpos, np.float32))[None])
        for obj, pq in zip(self.u.objects, np.asarray(object_poses, float).reshape(-1, 7), strict=True):
            obj.set_pose(Pose.create(sapien.Pose(p=pq[:3].astype(np.float32), q=pq[3:].astype(np.float32))))
        if goal_pose is not None:
            for goal in self.u._goal_actors():
                goal.set_pose(Pose.create(sapien.Pose(p=np.asarray(goal_pose[:3], np.float32),
                                                      q=np.asarray(goal_pose[3:], np.float32))))

    def raw(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera's whole cloud (world, float32) and its segment labels, before crop and sampling."""
        xyz, _, ids = cam.render_camera(self.u, self.u.camera_spec.uid)
        return xyz, cam.labels_for_ids(ids, self.u.segment_of_id)

    def workspace(self) -> cam.PointCloud:
        """What the environment observes: the cropped, FPS-sampled cloud the source demonstrations record."""
        return self.u.workspace_point_cloud()


def with_camera_clouds(demo: Demo, demo_path: Path | str,
                       progress: Callable[[int, int], None] | None = None) -> Demo:
    """A copy of ``demo`` with the front camera's workspace cloud of every recorded step (SAPIEN)."""
    asset = demo_asset(demo, demo_path)
    points, rgb, seg = [], [], []
    with ReplayCamera(demo.task, asset, seed=int(demo.seed or 0)) as replay:
        for t in range(demo.num_steps):
            replay.set_state(demo.qpos[t], demo.object_pose[t], demo.goal_pose[t])
            pc = replay.workspace()
            points.append(pc.xyz)
            rgb.append(pc.rgb)
            seg.append(pc.segment)
            if progress is not None:
                progress(t + 1, demo.num_steps)
    n = max(len(p) for p in points)

    def stack(rows):
        return np.stack([r if len(r) == n else np.concatenate([r, np.repeat(r[-1:], n - len(r), axis=0)])
                         for r in rows])

    extra = {**demo.extra, "point_colors": "segment", "camera_clouds": "rendered from the recorded states (SAPIEN)"}
    return dataclasses.replace(demo, points=stack(points).astype(np.float32), point_rgb=stack(rgb).astype(np.uint8),
                               point_segment=stack(seg).astype(np.uint8), extra=extra)
