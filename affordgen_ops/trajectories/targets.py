"""Getting a task ready to generate on any mesh file: its source, its demonstrations, the mesh's keypoints.

The Dagster graph does this in stages (canonical meshes, task source, keypoint correspondences); the
command line and the benchmark do it here, in one process, with the same library functions:
``ensure_task_source`` (the task's source record and at least one source demonstration),
``canonical_target`` (a raw mesh file put into its category's canonical frame and written beside the
run's outputs) and ``transferred_keypoints`` (the source's two points carried onto it by
``correspondence.transfer_keypoints``).
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from affordgen_ops.conventions import BUNDLED_MESH_LIBRARY, TASKS
from affordgen_ops.errors import AffordGenError
from affordgen_ops.storage import write_bytes_atomic, write_json_atomic

PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: Camera elevations for a keypoint the default rig cannot see (the same as the keypoint_correspondences
#: asset's ``ELEVATIONS_WITH_BELOW``).
ELEVATIONS_WITH_BELOW = (20.0, 50.0, -40.0)


def default_storage_root() -> Path:
    """``$AFFORDGEN_STORAGE_ROOT`` or the project's ``storage/`` (as ``pipelines.resources`` has it)."""
    import os

    root = os.environ.get("AFFORDGEN_STORAGE_ROOT")
    return Path(root) if root else PROJECT_ROOT / "storage"


def default_library() -> Path:
    import os

    root = os.environ.get("AFFORDGEN_MESH_LIBRARY")
    return Path(root) if root else PROJECT_ROOT / BUNDLED_MESH_LIBRARY


def ensure_task_source(task: str, source_dir: Path, library: Path | None = None, record: bool = True,
                       log=None) -> list[Path]:
    """The task's source demonstrations under ``source_dir``, preparing the source and recording one
    demonstration with the task's expert when there are none (``record``). Returns the demo paths."""
    from affordgen_ops.task_source import SOURCE_RECORD, prepare_task_source, source_demo_paths, source_entry
    from affordgen_ops.trajectories.source import record_source_demo, usable_demo

    say = log or (lambda msg: print(msg, file=sys.stderr))
    spec = TASKS[task]
    source_dir = Path(source_dir)
    stale = _stale_source_key(source_dir / SOURCE_RECORD, spec.source_mesh_key)
    if stale is not None:
        # demonstrations recorded on another mesh than the designated source cannot be replayed from its points
        say(f"{task}: {source_dir} holds source {stale}, the designated source is "
            f"{spec.source_mesh_key}: preparing and recording it again")
        shutil.rmtree(source_dir)
    if not (source_dir / SOURCE_RECORD).exists():
        say(f"{task}: preparing the task source in {source_dir}")
        prepare_task_source(spec, source_entry(spec, Path(library or default_library())), source_dir)
    demos = [p for p in source_demo_paths(source_dir) if usable_demo(p)]
    if not demos and record:
        say(f"{task}: no usable source demonstration in {source_dir / 'demos'}: recording with the expert")
        demos = record_source_demo(task, source_dir)
    if not demos:
        raise AffordGenError(f"{source_dir / 'demos'}: no source demonstrations (*.mcap) for {task}")
    return demos


def _stale_source_key(record: Path, designated: str) -> str | None:
    """The source key a task source record names when it is not ``designated`` (None: current or absent)."""
    try:
        key = json.loads(record.read_text()).get("source_key")
    except (OSError, ValueError):
        return None
    return key if key and key != designated else None


@dataclass(frozen=True)
class CanonicalTarget:
    """A mesh file brought into its category's canonical frame for generation."""

    source_file: Path
    mesh_path: Path  #: canonical-frame copy (OBJ), metres
    mesh: trimesh.Trimesh
    raw_to_canonical: np.ndarray


def canonical_target(mesh_file: Path, category: str, out_dir: Path) -> CanonicalTarget:
    """Canonicalise ``mesh_file`` (``canonicalisation.canonicalize``) and write it to ``out_dir/mesh.obj``."""
    from affordgen_ops.canonicalisation import canonicalize
    from affordgen_ops.meshes.io import load_mesh

    mesh = load_mesh(Path(mesh_file))
    result = canonicalize(mesh, category)
    out = Path(out_dir) / "mesh.obj"
    write_bytes_atomic(out, result.mesh.export(file_type="obj").encode())
    return CanonicalTarget(Path(mesh_file), out, result.mesh, np.asarray(result.raw_to_canonical, dtype=float))


def transferred_keypoints(task: str, source_dir: Path, target_mesh: trimesh.Trimesh,
                          raw_to_canonical: np.ndarray | None = None) -> dict[str, dict]:
    """The task's two points carried from its source mesh onto ``target_mesh`` (canonical frame).

    Returns name -> {"canonical": [x, y, z], "confidence": c}, under the target category's names.
    """
    from affordgen_ops.correspondence import config_for_aligned, transfer_keypoints
    from affordgen_ops.task_source import read_task_source

    source = read_task_source(Path(source_dir))
    spec = TASKS[task]
    # as the keypoint_correspondences asset does: the source arrives already turned into the target's frame
    # (TaskSource.alignment), so the command line and the benchmark transfer exactly as the pipeline does
    config = config_for_aligned(spec.source_category, spec.category)
    try:
        result = transfer_keypoints(source.load_mesh(), source.keypoints_for_target(), target_mesh,
                                    config, target_raw_to_canonical=raw_to_canonical)
    except AffordGenError as exc:
        # a point no default camera sees (a shoe's sole_center, underneath): the asset's fallback, a rig that
        # also looks from below (assets/task_assets._transfer_with_views_from_below)
        if "no source neighbour is visible" not in str(exc):
            raise
        result = transfer_keypoints(source.load_mesh(), source.keypoints_for_target(), target_mesh,
                                    config.replace(elevations_deg=ELEVATIONS_WITH_BELOW),
                                    target_raw_to_canonical=raw_to_canonical)
    out = {}
    for name in (spec.affording_point, spec.function_point):
        kp = result.keypoints[name]
        out[name] = {"canonical": [float(c) for c in kp.canonical], "confidence": float(kp.confidence)}
    return out


def write_keypoints(path: Path, keypoints: dict[str, dict]) -> Path:
    return write_json_atomic(Path(path), keypoints)


def keypoints_from_correspondence(path: Path, task: str) -> dict[str, np.ndarray]:
    """The task's two points (canonical frame) from a ``keypoint_correspondences`` record
    (``<storage>/keypoint_correspondences/<task>/<mesh>/correspondence.json``)."""

    from affordgen_ops.errors import MeshInputError

    path = Path(path)
    try:
        record = json.loads(path.read_text())
        points = record["keypoints"]
    except (OSError, ValueError, KeyError) as exc:
        raise MeshInputError(path, f"not a readable correspondence record ({type(exc).__name__})") from None
    spec = TASKS[task]
    missing = [k for k in (spec.affording_point, spec.function_point) if k not in points]
    if missing:
        raise MeshInputError(path, f"no {', '.join(missing)} for {task}")
    return {k: np.asarray(points[k]["canonical"], dtype=float) for k in (spec.affording_point, spec.function_point)}
