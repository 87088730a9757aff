"""Scripted experts, one module per task, standing in for the teleoperator of the source demonstrations.

``run_episode(env, seed)`` plays the task's expert on an environment from ``affordgen_ops.sim``;
``record_source_demos`` records episodes as MCAP demonstrations (``affordgen_ops.demos``), the
library function behind the ``source_demos`` asset and ``affordgen demo record``.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.conventions import TASKS
from affordgen_ops.errors import AffordGenError
from affordgen_ops.experts.base import Expert, ExpertResult
from affordgen_ops.experts.planning import EXPERT_PLANNING, PlanningConfig

#: The expert class of each task, as "module:Class" under affordgen_ops.experts.
EXPERTS: dict[str, str] = {
    "teapot-pour": "teapot_pour:TeapotPourExpert",
    "mug-hang": "mug_hang:MugHangExpert",
    "knife-cut": "knife_cut:KnifeCutExpert",
    "shoe-organize": "shoe_organize:ShoeOrganizeExpert",
    "mug-pour": "mug_pour:MugPourExpert",
    "handbag-hang": "handbag_hang:HandbagHangExpert",
    "saw-cut": "saw_cut:SawCutExpert",
}


def expert_class(task: str) -> type[Expert]:
    if task not in EXPERTS:
        raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(EXPERTS)})")
    module, name = EXPERTS[task].split(":")
    return getattr(importlib.import_module(f"affordgen_ops.experts.{module}"), name)


def run_episode(
    env,
    seed: int,
    object_poses: list | None = None,
    on_step=None,
    config: PlanningConfig = EXPERT_PLANNING,
    max_steps: int = 1500,
) -> ExpertResult:
    """Reset ``env`` (to ``seed``'s sampled poses, or to ``object_poses``) and play its task's expert.

    The scene is rebuilt at every reset, so an episode depends on its seed alone, not on the episodes
    played before it in the same environment (PhysX keeps contact caches across soft resets).
    """
    options: dict[str, Any] = {"reconfigure": True}
    if object_poses is not None:
        options["object_poses"] = object_poses
    env.reset(seed=int(seed), options=options)
    expert = expert_class(env.unwrapped.TASK)(env, config=config, on_step=on_step, max_steps=max_steps)
    return expert.run()


@dataclass
class EpisodeSummary:
    seed: int
    success: bool
    steps: int
    failure: str
    wall_s: float
    demo: str | None  #: path of the MCAP (None when not recorded)
    initial_poses: list[list[float]]  #: (x, y, yaw_deg) of each object at the start


def record_source_demos(
    task: str,
    mesh_path: Path | str | None = None,
    keypoints: dict[str, Any] | None = None,
    episodes: int = 1,
    seed: int = 0,
    out_dir: Path | str = "storage/source_demos",
    point_cloud: bool = True,
    library: Path | None = None,
    camera=None,
    min_successes: int = 0,
    max_episodes: int = 0,
) -> dict[str, Any]:
    """Run the task's expert for ``episodes`` episodes (seeds ``seed``, ``seed + 1``, ...) and record them.

    ``mesh_path`` is a canonical-frame mesh when ``keypoints`` (canonical frame) are given, else a mesh
    file in any frame with a sidecar (canonicalised on the way); neither: the category's source mesh.
    Every episode is written as ``episode_<seed>.mcap`` in ``out_dir`` (replaced as a whole) with its
    annotations; the summary (also ``summary.json``) names the first successful one as the source demo.
    ``camera`` (a ``sim.camera.CameraSpec``) replaces the front camera's defaults. With ``min_successes``,
    episodes go on past ``episodes`` with the next seeds until that many succeeded or ``max_episodes`` ran:
    an expert at 98 % still fails some seed, and one failed seed must not leave a task without a source.
    """
    from affordgen_ops.demos import DemoRecorder, annotate, write_demo
    from affordgen_ops.sim import make_env
    from affordgen_ops.sim.assets import asset_from_canonical, asset_from_mesh_file, source_asset
    from affordgen_ops.sim.scene import TablePose
    from affordgen_ops.storage import atomic_directory, write_json_atomic

    if task not in TASKS:
        raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    if episodes < 1:
        raise AffordGenError("episodes must be at least 1")
    category = TASKS[task].category
    if mesh_path is None:
        asset = source_asset(category, library=library)
    elif keypoints is not None:
        asset = asset_from_canonical(Path(mesh_path), category, keypoints)
    else:
        asset = asset_from_mesh_file(Path(mesh_path), category)
    out_dir = Path(out_dir)
    env = make_env(task, asset, **({"camera_spec": camera} if camera is not None else {}))
    results: list[EpisodeSummary] = []
    try:
        with atomic_directory(out_dir) as tmp:
            k = 0
            while k < episodes or (sum(r.success for r in results) < min_successes and k < max(episodes, max_episodes)):
                s = seed + k
                k += 1
                recorder = DemoRecorder(env, point_cloud=point_cloud)
                result = run_episode(env, s, on_step=recorder)
                poses = [TablePose.from_matrix(m) for m in env.unwrapped.object_poses0]
                demo_path = None
                if result.steps > 0:
                    demo = recorder.demo()
                    demo.success, demo.seed = bool(result.success), s
                    demo.extra.update(
                        {"failure": result.failure, "expert_segments": [list(x) for x in result.segments]}
                    )
                    if result.success and result.segments:
                        demo.annotations = annotate(demo, result.segments)
                    name = f"episode_{s:04d}.mcap"
                    write_demo(demo, Path(tmp) / name)
                    demo_path = str(out_dir / name)
                results.append(
                    EpisodeSummary(
                        s,
                        bool(result.success),
                        result.steps,
                        result.failure,
                        round(result.wall_s, 2),
                        demo_path,
                        [[p.x, p.y, p.yaw_deg] for p in poses],
                    )
                )
            summary = _summary(task, asset, results, out_dir)
            write_json_atomic(Path(tmp) / "summary.json", summary)
    finally:
        env.close()
    return summary


def _summary(task: str, asset, results: list[EpisodeSummary], out_dir: Path) -> dict[str, Any]:
    successes = [r for r in results if r.success]
    return {
        "task": task,
        "mesh": {"path": str(asset.mesh_path), "name": asset.name, "category": asset.category},
        "episodes": [asdict(r) for r in results],
        "num_episodes": len(results),
        "success_rate": len(successes) / len(results),
        "source_demo": successes[0].demo if successes else None,
        "out_dir": str(out_dir),
    }


def summary_json(summary: dict[str, Any]) -> str:
    return json.dumps(summary, indent=2, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o))


__all__ = ["EXPERTS", "EpisodeSummary", "ExpertResult", "expert_class", "record_source_demos", "run_episode"]
