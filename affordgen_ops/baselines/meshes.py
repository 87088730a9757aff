"""A baseline's mesh: the task's source mesh carried by one affine map, written as a mesh of its own.

Every baseline mesh is the source's canonical mesh under a map ``A`` (4x4): the task's ``source_alignment``
(a cross-category source turned into the target category's frame), a translation that rests it again on
z = 0 with its footprint centred, and for CPGen a stretch (``stretch.stretch_matrix``). Its folder holds:

- ``mesh.obj``: the mapped mesh, canonical frame, metres (every vertex is ``A`` times the source's);
- ``mesh.json``: a sidecar like the library's -- category, the keypoints mapped by ``A`` (exactly where
  the source's surface moved), ``raw_to_canonical`` the identity, and ``generator`` the provenance (the
  method, the source's key and content hash, the factors, the seeds);
- ``canonical.json``: the canonical-store record (``canonical_store.read_canonical`` reads the folder
  like any canonical mesh: extents, diagonal, content hash);
- ``mesh.obj.coacd.ply``: its convex decomposition in ``sim.convex``'s cache format, made by mapping the
  source's hulls by ``A`` -- a linear map keeps a hull convex and the handle's hole open in proportion, so
  no CoACD run per copy -- under the header ``convex_parts`` looks for, so the simulator reads it as cached.

The same inputs give the same bytes; a folder whose record already matches is kept as it is (cached).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from affordgen_ops.canonical_store import MESH_FILE, RECORD_FILE, STORE_VERSION, read_canonical
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sidecar import sidecar_path, transform_points
from affordgen_ops.storage import atomic_directory, sha256_file
from affordgen_ops.task_source import TaskSource

#: Bumped when what is written here changes meaning (a kept folder of another version is rewritten).
BASELINE_MESH_VERSION = "1"


@dataclass(frozen=True)
class BaselineMesh:
    """A written baseline mesh, as generation takes it."""

    name: str
    directory: Path
    mesh_path: Path
    keypoints: dict[str, np.ndarray]  #: canonical frame, under the task's (target category's) names
    content_hash: str
    extents_m: tuple[float, float, float]
    watertight: bool


def source_keypoints(source: TaskSource) -> dict[str, np.ndarray]:
    """The source's points in the *source's* canonical frame (the copy's map turns them with the mesh), under
    the target category's names: the task's two, and for an in-category task every other annotated one."""
    points = {}
    if source.task.source_category == source.task.category:
        points.update({k: np.asarray(v, dtype=float) for k, v in source.canonical.keypoints.items()})
    points[source.task.affording_point] = np.asarray(source.affording_point, dtype=float)
    points[source.task.function_point] = np.asarray(source.function_point, dtype=float)
    return points


def rest_matrix(source: TaskSource) -> np.ndarray:
    """The source's alignment into the target frame, then the shift that makes it canonical again."""
    aligned = source.alignment
    vertices = transform_points(aligned, np.asarray(source.canonical.load_mesh().vertices))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    shift = np.eye(4)
    shift[:3, 3] = [-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]
    return shift @ aligned


def rested_extents(source: TaskSource) -> np.ndarray:
    """The extents of the source's box in the target category's frame (before any stretch)."""
    vertices = transform_points(rest_matrix(source), np.asarray(source.canonical.load_mesh().vertices))
    return vertices.max(axis=0) - vertices.min(axis=0)


def mapped_source(source: TaskSource, transform: np.ndarray) -> tuple[trimesh.Trimesh, dict[str, np.ndarray]]:
    """The source's canonical mesh and its points (``source_keypoints``), both mapped by ``transform``."""
    transform = np.asarray(transform, dtype=float)
    mesh = source.canonical.load_mesh().copy()
    mesh.apply_transform(transform)
    return mesh, {k: transform_points(transform, v[None])[0] for k, v in source_keypoints(source).items()}


def write_baseline_mesh(source: TaskSource, transform: np.ndarray, out_dir: Path, name: str,
                        provenance: dict[str, Any]) -> BaselineMesh:
    """Write the source mapped by ``transform`` (from the source's canonical frame) into ``out_dir``.

    ``provenance`` (JSON) goes into the sidecar's ``generator`` beside the map and the source's identity;
    a folder already holding the same is kept.
    """
    from affordgen_ops.sim.convex import DEFAULT_DECOMPOSITION, _hulls_ply, cache_path, convex_parts

    out_dir = Path(out_dir)
    transform = np.asarray(transform, dtype=float)
    generator = {
        "family": "baseline_copy", "version": BASELINE_MESH_VERSION, "name": name,
        "source_key": source.canonical.key, "source_category": source.task.source_category,
        "source_content_hash": source.canonical.summary.get("content_hash", ""),
        "source_mesh_sha256": sha256_file(source.canonical.mesh_path),
        "transform": np.round(transform, 12).tolist(), **provenance,
    }
    kept = _kept(out_dir, generator)
    if kept is not None:
        return kept
    mesh, keypoints = mapped_source(source, transform)
    _, source_hulls = convex_parts(source.canonical.mesh_path)
    hulls = [h.copy() for h in source_hulls]
    for hull in hulls:
        hull.apply_transform(transform)
    extents = mesh.bounds[1] - mesh.bounds[0]
    with atomic_directory(out_dir) as tmp:
        mesh_path = tmp / MESH_FILE
        mesh.export(mesh_path)
        digest = sha256_file(mesh_path)
        cache_path(mesh_path).write_bytes(_hulls_ply(hulls, DEFAULT_DECOMPOSITION.header(digest)))
        sidecar = {"category": source.task.category,
                   "keypoints": {k: [float(c) for c in v] for k, v in keypoints.items()},
                   "raw_to_canonical": np.eye(4).tolist(), "generator": generator}
        sidecar_path(mesh_path).write_text(json.dumps(sidecar, indent=1, sort_keys=True) + "\n")
        record = {
            "category": source.task.category, "key": name, "source_file": str(source.canonical.mesh_path),
            "content_hash": digest, "store_version": STORE_VERSION, "raw_to_canonical": np.eye(4).tolist(),
            "keypoints": sidecar["keypoints"], "extents_m": [round(float(e), 6) for e in extents],
            "bbox_diagonal_m": round(float(np.linalg.norm(extents)), 6), "watertight": bool(mesh.is_watertight),
            "baseline": generator,
        }
        (tmp / RECORD_FILE).write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return read_baseline_mesh(out_dir)


def read_baseline_mesh(directory: Path) -> BaselineMesh:
    """A folder ``write_baseline_mesh`` wrote; anything else is one line naming it."""
    directory = Path(directory)
    canonical = read_canonical(directory)
    if "baseline" not in canonical.summary:
        raise AffordGenError(f"{directory}: a canonical mesh, but not a baseline copy (no baseline record)")
    s = canonical.summary
    return BaselineMesh(canonical.key, directory, canonical.mesh_path, canonical.keypoints, s["content_hash"],
                        tuple(s["extents_m"]), bool(s["watertight"]))


def _kept(out_dir: Path, generator: dict[str, Any]) -> BaselineMesh | None:
    from affordgen_ops.sim.convex import cache_path

    try:
        record = json.loads((out_dir / RECORD_FILE).read_text())
    except (OSError, ValueError):
        return None
    mesh_path = out_dir / MESH_FILE
    if (record.get("baseline") != json.loads(json.dumps(generator)) or not mesh_path.is_file()
            or not cache_path(mesh_path).is_file() or sha256_file(mesh_path) != record.get("content_hash")):
        return None
    return read_baseline_mesh(out_dir)

