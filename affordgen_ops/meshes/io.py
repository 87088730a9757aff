"""Load any mesh file a user drops in (OBJ, PLY, STL, GLB/GLTF, OFF) as one validated triangle mesh.

Real meshes arrive in millimetres or arbitrary units, as open surfaces or hundreds of pieces; that is
all accepted. What is rejected, with one line naming the file, is what no later stage can use: empty
or non-mesh bytes, NaN or infinite vertices, zero-area or degenerate geometry, absurd sizes.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import trimesh

from affordgen_ops.conventions import MESH_EXTENSIONS
from affordgen_ops.errors import MeshInputError

#: Largest bounding-box diagonal accepted, in file units (1e5 covers metres to micrometres scenes).
MAX_EXTENT_UNITS = 1e5
#: Smallest bounding-box diagonal accepted, in file units.
MIN_EXTENT_UNITS = 1e-6
#: Files larger than this are refused before parsing (bytes).
MAX_FILE_BYTES = 512 * 1024 * 1024


def content_hash(path: Path, extra: Path | None = None) -> str:
    """SHA-256 of a mesh file's bytes (and of its sidecar's, when given and present)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    if extra is not None and Path(extra).exists():
        digest.update(b"\0sidecar\0")
        digest.update(Path(extra).read_bytes())
    return digest.hexdigest()


def load_mesh(path: Path | str) -> trimesh.Trimesh:
    """Read ``path`` into a single ``trimesh.Trimesh`` (scenes are flattened), or raise ``MeshInputError``."""
    path = Path(path)
    ext = path.suffix.lower().lstrip(".")
    if ext not in MESH_EXTENSIONS:
        raise MeshInputError(path, f"unsupported mesh format '.{ext}' (expected one of {', '.join(MESH_EXTENSIONS)})")
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise MeshInputError(path, f"cannot read file ({exc.strerror})") from None
    if size == 0:
        raise MeshInputError(path, "file is empty")
    if size > MAX_FILE_BYTES:
        raise MeshInputError(path, f"file is {size / 2**20:.0f} MiB, over the {MAX_FILE_BYTES / 2**20:.0f} MiB limit")
    logging.getLogger("trimesh").setLevel(logging.ERROR)
    try:
        loaded = trimesh.load(path, file_type=ext, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad bytes; all mean the same to a user
        raise MeshInputError(path, f"not a readable {ext.upper()} mesh ({_first_line(exc)})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshInputError(path, f"not a readable {ext.upper()} mesh (no triangles found)")
    return validate_mesh(loaded, path)


def validate_mesh(mesh: trimesh.Trimesh, path: Path) -> trimesh.Trimesh:
    """Reject geometry no stage can use; return a cleaned copy (unused and duplicate vertices merged)."""
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshInputError(path, "mesh has no triangles")
    if not np.all(np.isfinite(vertices)):
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise MeshInputError(path, f"{bad} vertices are NaN or infinite")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshInputError(path, "faces index vertices that do not exist")
    extent = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    if extent > MAX_EXTENT_UNITS:
        raise MeshInputError(
            path, f"absurd size: bounding-box diagonal {extent:.3g} units (limit {MAX_EXTENT_UNITS:g})"
        )
    if extent < MIN_EXTENT_UNITS:
        raise MeshInputError(path, f"degenerate: bounding-box diagonal {extent:.3g} units")
    cleaned = trimesh.Trimesh(vertices=vertices, faces=faces, process=True, validate=False)
    areas = cleaned.area_faces
    keep = areas > (extent**2) * 1e-14
    if not keep.any():
        raise MeshInputError(path, "degenerate: every triangle has zero area")
    cleaned.update_faces(keep)
    cleaned.remove_unreferenced_vertices()
    spread = np.linalg.svd(cleaned.vertices - cleaned.vertices.mean(axis=0), compute_uv=False)
    if spread[1] < spread[0] * 1e-6:
        raise MeshInputError(path, "degenerate: all vertices lie on a line")
    if spread[2] < spread[0] * 1e-6:
        raise MeshInputError(path, "degenerate: all vertices lie in a plane (a flat sheet has no volume to grasp)")
    return cleaned


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:120]
