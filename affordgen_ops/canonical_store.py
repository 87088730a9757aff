"""The canonical-mesh store: what canonicalisation writes per mesh, and how later stages read it back.

One folder per mesh (``<storage>/canonical_meshes/<category>/<key>/``) holding ``mesh.obj`` (canonical
frame, metres), ``canonical.json`` (transform, scale, quality, keypoints in the canonical frame when
the file's sidecar had them) and ``preview.png``. The folder is replaced as a whole, so a reader sees
either the previous complete output or the new one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from affordgen_ops.conventions import KEYPOINTS
from affordgen_ops.errors import AffordGenError, MeshInputError
from affordgen_ops.meshes.catalog import MeshEntry, entry_hash
from affordgen_ops.meshes.io import load_mesh
from affordgen_ops.previews import render_views_png
from affordgen_ops.sidecar import read_sidecar_for, transform_points
from affordgen_ops.storage import atomic_directory

#: Bumped whenever what is written here changes meaning; it is the asset's code version.
STORE_VERSION = "1"
MESH_FILE = "mesh.obj"
RECORD_FILE = "canonical.json"
PREVIEW_FILE = "preview.png"


@dataclass(frozen=True)
class CanonicalOutput:
    """What one canonicalisation wrote, for the asset's metadata and checks."""

    directory: Path
    mesh_path: Path
    summary: dict[str, Any]
    content_hash: str
    has_keypoints: bool
    missing_keypoints: list[str]
    preview_png: bytes


@dataclass(frozen=True)
class CanonicalMesh:
    """A canonical mesh as later stages read it."""

    category: str
    key: str
    mesh_path: Path
    raw_to_canonical: np.ndarray
    keypoints: dict[str, np.ndarray]  #: canonical frame; empty when the file had no sidecar keypoints
    summary: dict[str, Any]

    def load_mesh(self) -> trimesh.Trimesh:
        return trimesh.load(self.mesh_path, force="mesh", process=False)


def canonicalise_entry(
    entry: MeshEntry,
    out_dir: Path,
    estimator: str = "geometric",
    size_range: tuple[float | None, float | None] = (None, None),
) -> CanonicalOutput:
    """Canonicalise one library file and write its folder atomically; raise ``AffordGenError`` on bad input."""
    from affordgen_ops.canonicalisation import canonicalize_file_for_store

    digest = entry_hash(entry)
    mesh = load_mesh(entry.path)
    sidecar = read_sidecar_for(entry.path)
    if sidecar is not None and sidecar.category not in (None, entry.category):
        raise MeshInputError(
            entry.sidecar, f"sidecar says category {sidecar.category!r}, folder says {entry.category!r}"
        )
    result, summary = canonicalize_file_for_store(mesh, entry.category, estimator=estimator, size_range=size_range)
    transform = np.asarray(summary["raw_to_canonical"], dtype=float)
    keypoints = {k: transform_points(transform, v[None])[0] for k, v in (sidecar.keypoints if sidecar else {}).items()}
    expected = KEYPOINTS[entry.category]
    missing = [k for k in expected if k not in keypoints] if keypoints else []
    preview = render_views_png(result.mesh, keypoints, title=f"{entry.category}/{entry.key} (canonical)")
    record = {
        "category": entry.category,
        "key": entry.key,
        "source_file": str(entry.path),
        "content_hash": digest,
        "store_version": STORE_VERSION,
        "keypoints": {k: [float(c) for c in v] for k, v in keypoints.items()},
        **summary,
    }
    with atomic_directory(out_dir) as tmp:
        result.mesh.export(tmp / MESH_FILE)
        (tmp / RECORD_FILE).write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
        (tmp / PREVIEW_FILE).write_bytes(preview)
    return CanonicalOutput(
        directory=Path(out_dir),
        mesh_path=Path(out_dir) / MESH_FILE,
        summary=summary,
        content_hash=digest,
        has_keypoints=bool(keypoints),
        missing_keypoints=missing,
        preview_png=preview,
    )


def read_canonical(directory: Path) -> CanonicalMesh:
    """Read a folder written by ``canonicalise_entry``; a missing one names the folder and what to run."""
    directory = Path(directory)
    record_path = directory / RECORD_FILE
    if not record_path.exists():
        raise AffordGenError(f"{directory}: no canonical mesh here (materialise canonical_meshes first)")
    record = json.loads(record_path.read_text())
    return CanonicalMesh(
        category=record["category"],
        key=record["key"],
        mesh_path=directory / MESH_FILE,
        raw_to_canonical=np.asarray(record["raw_to_canonical"], dtype=float),
        keypoints={k: np.asarray(v, dtype=float) for k, v in record.get("keypoints", {}).items()},
        summary=record,
    )
