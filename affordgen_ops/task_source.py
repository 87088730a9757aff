"""A task's source: its source mesh in the canonical frame and the annotated affording and function points.

Every later stage of a task starts from this one record (``<storage>/source_demos/<task>/``): the
correspondence stage carries its two points onto each mesh of the task's category, the generation
stage replays the source demonstrations recorded next to it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from affordgen_ops.canonical_store import CanonicalMesh, canonicalise_entry, read_canonical
from affordgen_ops.conventions import TASKS, TaskSpec
from affordgen_ops.errors import AffordGenError
from affordgen_ops.meshes.catalog import MeshEntry, resolve_key
from affordgen_ops.storage import write_json_atomic

SOURCE_MESH_DIR = "source_mesh"
SOURCE_RECORD = "source.json"
#: Recorded (or imported) source demonstrations of the task, one MCAP file each (``affordgen_ops.demos``).
DEMOS_DIR = "demos"


@dataclass(frozen=True)
class TaskSource:
    """The source of one task, as later stages read it."""

    task: TaskSpec
    canonical: CanonicalMesh
    affording_point: np.ndarray  #: source canonical frame, metres
    function_point: np.ndarray

    @property
    def alignment(self) -> np.ndarray:
        """4x4 turn of the source's canonical frame into the target category's (``TaskSpec.source_alignment``)."""
        matrix = np.eye(4)
        matrix[:3, :3] = np.asarray(self.task.source_alignment, dtype=float)
        return matrix

    def keypoints_for_target(self) -> dict[str, np.ndarray]:
        """The two points, aligned to the target category's frame, under the *target* category's names."""
        turn = self.alignment[:3, :3]
        return {self.task.affording_point: turn @ self.affording_point,
                self.task.function_point: turn @ self.function_point}

    def load_mesh(self) -> trimesh.Trimesh:
        """The source mesh aligned to the target category's canonical frame (as its points are)."""
        mesh = self.canonical.load_mesh()
        if not np.allclose(self.alignment, np.eye(4)):
            mesh.apply_transform(self.alignment)
        return mesh


def task_spec(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise AffordGenError(f"unknown task {name!r} (expected one of {', '.join(TASKS)})") from None


def source_entry(task: TaskSpec, library: Path, source_key: str | None = None) -> MeshEntry:
    """The library file of a task's source mesh (``TaskSpec.source_mesh_key`` by default)."""
    return resolve_key(library, task.source_category, source_key or task.source_mesh_key)


def prepare_task_source(task: TaskSpec, entry: MeshEntry, out_dir: Path) -> TaskSource:
    """Canonicalise the source mesh into ``out_dir`` and record its two annotated points.

    The points come from the source mesh's sidecar (its keypoints, mapped into the canonical frame);
    a source without them cannot seed a task, which is said in one line naming the file.
    """
    out_dir = Path(out_dir)
    canonicalise_entry(entry, out_dir / SOURCE_MESH_DIR)
    canonical = read_canonical(out_dir / SOURCE_MESH_DIR)
    names = (task.source_affording_point, task.source_function_point)
    missing = [n for n in names if n not in canonical.keypoints]
    if missing:
        raise AffordGenError(
            f"{entry.sidecar.name}: source mesh of {task.name} lacks keypoint(s) {', '.join(missing)} in its sidecar"
        )
    write_json_atomic(out_dir / SOURCE_RECORD, {
        "task": task.name,
        "source_category": task.source_category,
        "source_key": entry.key,
        "source_file": str(entry.path),
        "affording_point": {"name": names[0], "canonical": canonical.keypoints[names[0]].tolist()},
        "function_point": {"name": names[1], "canonical": canonical.keypoints[names[1]].tolist()},
    })
    return read_task_source(out_dir)


def read_task_source(directory: Path) -> TaskSource:
    """Read what ``prepare_task_source`` wrote; a missing one says which asset to materialise."""
    directory = Path(directory)
    record_path = directory / SOURCE_RECORD
    if not record_path.exists():
        raise AffordGenError(f"{directory}: no task source here (materialise source_demos for this task first)")
    record = json.loads(record_path.read_text())
    return TaskSource(
        task=task_spec(record["task"]),
        canonical=read_canonical(directory / SOURCE_MESH_DIR),
        affording_point=np.asarray(record["affording_point"]["canonical"], dtype=float),
        function_point=np.asarray(record["function_point"]["canonical"], dtype=float),
    )


def source_demo_paths(directory: Path) -> list[Path]:
    """The task's recorded source demonstrations (``<directory>/demos/*.mcap``), in name order."""
    return sorted((Path(directory) / DEMOS_DIR).glob("*.mcap"))


#: Seeds tried past the requested episodes while none has succeeded (the experts fail 0-2 % of seeds).
EXTRA_SOURCE_SEEDS = 4


def record_task_demos(source: TaskSource, out_dir: Path, episodes: int, seed: int,
                      log: Callable[[str], None] = print, point_cloud: bool = True) -> dict[str, Any]:
    """Record the source task's expert on the (canonical) source mesh into ``<out_dir>/demos``.

    At least one episode must succeed: a task without a successful source demonstration has nothing
    to replay, so while none has, up to ``EXTRA_SOURCE_SEEDS`` more seeds are tried. ``episodes = 0``
    records nothing (the source mesh and points alone).
    """
    if episodes <= 0:
        return {"num_episodes": 0, "success_rate": 0.0, "source_demo": None}
    from affordgen_ops.experts import record_source_demos

    log(f"recording {episodes} {source.task.source_task} expert episode(s) on {source.canonical.key}")
    summary = record_source_demos(
        source.task.source_task, mesh_path=source.canonical.mesh_path, keypoints=source.canonical.keypoints,
        episodes=episodes, seed=seed, out_dir=Path(out_dir) / DEMOS_DIR, point_cloud=point_cloud,
        min_successes=1, max_episodes=episodes + EXTRA_SOURCE_SEEDS,
    )
    if summary["source_demo"] is None:
        failures = "; ".join(sorted({str(e["failure"]) for e in summary["episodes"]}))
        raise AffordGenError(
            f"{source.canonical.key}: the {source.task.source_task} expert failed all {summary['num_episodes']} "
            f"episode(s) from seed {seed} ({failures}); try another seed"
        )
    return summary
