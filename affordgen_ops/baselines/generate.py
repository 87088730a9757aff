"""A baseline's trajectories: its plan's meshes written, then every one through ``generate_for_mesh``.

The same generation as AffordGen's (``trajectories.generate.generate_for_mesh``: the source demonstration
replayed through the mesh's points, planned transitions, the simulator's physical check), with one
environment for every mesh of the run (``GenerationSession``). What differs is only the meshes and their
points: the source's own for DemoGen-style, the stretched copies' (moved with the stretch) for CPGen-style.

Output under ``out_dir``: ``<mesh name>/trajectories.parquet`` per mesh (the trajectories asset's format:
the episodes stage reads it unchanged) and ``baseline.json`` (the plan, the stretch range and the boxes it
came from, each mesh's outcome). A mesh that cannot be written or simulated fails its own row (its error
in ``baseline.json``) and nothing else.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.baselines.meshes import BaselineMesh, rest_matrix, rested_extents, write_baseline_mesh
from affordgen_ops.baselines.plans import BaselinePlan, PlannedMesh, make_plan
from affordgen_ops.baselines.stretch import stretch_matrix
from affordgen_ops.errors import AffordGenError
from affordgen_ops.task_source import TaskSource, read_task_source

PARQUET_NAME = "trajectories.parquet"
RECORD_NAME = "baseline.json"
RECORD_SCHEMA = "affordgen.baseline_trajectories/1"


@dataclass
class BaselineSummary:
    """What one baseline run gave: per mesh, its outcome (or its error)."""

    plan: BaselinePlan
    meshes: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    generations: list = field(default_factory=list)  #: each mesh's ``GenerationSummary`` (not in the JSON)

    @property
    def attempts(self) -> int:
        return sum(m.get("attempts", 0) for m in self.meshes)

    @property
    def successes(self) -> int:
        return sum(m.get("successes", 0) for m in self.meshes)

    @property
    def failed_meshes(self) -> list[str]:
        return [m["name"] for m in self.meshes if m.get("error")]

    def to_json(self) -> dict[str, Any]:
        rate = round(self.successes / self.attempts, 4) if self.attempts else 0.0
        return {"schema": RECORD_SCHEMA, "plan": self.plan.to_json(), "attempts": self.attempts,
                "successes": self.successes, "yield": rate,
                "seconds": round(self.seconds, 3), "meshes": self.meshes}


def mesh_transform(source: TaskSource, planned: PlannedMesh) -> np.ndarray:
    """Source canonical frame -> the planned mesh's: aligned and rested, then stretched about the origin."""
    return stretch_matrix(planned.factors) @ rest_matrix(source)


def plan_for_source(method: str, source: TaskSource, demos: int, seed: int,
                    reference_boxes: dict[str, tuple[float, float, float]] | None = None) -> BaselinePlan:
    return make_plan(method, source.task.name, source.canonical.key, demos, seed, rested_extents(source),
                     reference_boxes)


def generate_baseline(
    method: str, source_dir: Path, meshes_dir: Path, out_dir: Path, demos: int, seed: int,
    reference_boxes: dict[str, tuple[float, float, float]] | None = None, *, simulate: bool = True,
    progress: Callable[[str], None] | None = None,
) -> BaselineSummary:
    """Generate ``method``'s ``demos`` attempts of the task whose source is ``source_dir``.

    ``meshes_dir`` receives the plan's meshes (one folder each, kept when already there); ``out_dir`` the
    parquets and ``baseline.json``. ``reference_boxes`` (CPGen): the canonical boxes the stretch spans.
    """
    from affordgen_ops.trajectories.generate import GenerationConfig, GenerationSession, demos_of, generate_for_mesh

    start = time.perf_counter()
    source = read_task_source(Path(source_dir))
    task = source.task.name
    plan = plan_for_source(method, source, demos, seed, reference_boxes)
    demo_paths = demos_of(Path(source_dir))
    summary = BaselineSummary(plan)
    out_dir = Path(out_dir)
    config = GenerationConfig(simulate=simulate)
    with GenerationSession(task, demo_paths, config.planning) as session:
        for n, planned in enumerate(plan.meshes):
            row: dict[str, Any] = {"name": planned.name, "factors": list(planned.factors), "poses": planned.poses}
            try:
                mesh = write_baseline_mesh(source, mesh_transform(source, planned), Path(meshes_dir) / planned.name,
                                           planned.name, {"method": method, "factors": list(planned.factors),
                                                          "seed": plan.seed, "run_seed": plan.run_seed})
                row.update(_mesh_row(mesh))
                (out_dir / planned.name).mkdir(parents=True, exist_ok=True)
                result = generate_for_mesh(task, session, mesh.mesh_path, mesh.keypoints, planned.poses, plan.run_seed,
                                           out_dir / planned.name / PARQUET_NAME, mesh_name=planned.name, config=config,
                                           progress=_pose_progress(f"{task}/{method} {planned.name}", progress)
                                           if planned.poses > 1 else None)
                summary.generations.append(result)
                row.update({"attempts": result.attempts, "successes": result.successes,
                            "failures_by_reason": dict(result.failures_by_reason),
                            "parquet": f"{planned.name}/{PARQUET_NAME}"})
            except AffordGenError as exc:
                row["error"] = " ".join(str(exc).split())
            summary.meshes.append(row)
            if progress is not None:
                state = row.get("error") or f"{row.get('successes', 0)}/{row.get('attempts', 0)} succeeded"
                progress(f"{task}/{method} mesh {n + 1}/{len(plan.meshes)} {planned.name}: {state}")
    summary.seconds = time.perf_counter() - start
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / RECORD_NAME).write_text(json.dumps(summary.to_json(), indent=1) + "\n")
    return summary


def _pose_progress(prefix: str, progress: Callable[[str], None] | None):
    """A ``generate_for_mesh`` progress callback that reports each pose of a many-pose mesh (DemoGen's)."""
    if progress is None:
        return None

    def report(i: int, n: int, outcome) -> None:
        state = "success" if outcome.success else (outcome.failure_reason or "planned")
        progress(f"{prefix} pose {i + 1}/{n}: {state}")

    return report


def read_baseline_record(directory: Path) -> dict[str, Any]:
    """The ``baseline.json`` of a baseline trajectories folder; one line naming it when it is not one."""
    path = Path(directory) / RECORD_NAME
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        raise AffordGenError(f"{path}: no baseline trajectories here (materialise baseline_trajectories "
                             "first)") from None
    if record.get("schema") != RECORD_SCHEMA:
        raise AffordGenError(f"{path}: not a baseline trajectories record (schema {record.get('schema')!r})")
    return record


def _mesh_row(mesh: BaselineMesh) -> dict[str, Any]:
    return {"mesh_file": str(mesh.mesh_path), "content_hash": mesh.content_hash,
            "extents_m": [round(e, 6) for e in mesh.extents_m], "watertight": mesh.watertight}
