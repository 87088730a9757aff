"""The JSON sidecar beside a mesh file: named keypoints (raw frame) and the raw-to-canonical transform.

``mug_003.obj`` has ``mug_003.json`` beside it::

    {"category": "mug",
     "keypoints": {"handle_grip": [x, y, z], ...},          # in the mesh file's own (raw) frame
     "raw_to_canonical": [[...4x4...]],                      # rotation * uniform scale, plus offset
     "generator": {"family": "mug", "seed": 3, "params": {...}}}

Every field is optional: a user's mesh may carry as much of it as they know.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.conventions import SIDECAR_SUFFIX
from affordgen_ops.errors import MeshInputError


@dataclass
class MeshSidecar:
    category: str | None = None
    keypoints: dict[str, np.ndarray] = field(default_factory=dict)
    raw_to_canonical: np.ndarray | None = None
    generator: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"keypoints": {k: [float(c) for c in v] for k, v in self.keypoints.items()}}
        if self.category is not None:
            out["category"] = self.category
        if self.raw_to_canonical is not None:
            out["raw_to_canonical"] = np.asarray(self.raw_to_canonical, dtype=float).tolist()
        if self.generator is not None:
            out["generator"] = self.generator
        return out

    def keypoints_in_canonical(self, raw_to_canonical: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The keypoints mapped by ``raw_to_canonical`` (the given one, else the sidecar's own)."""
        transform = self.raw_to_canonical if raw_to_canonical is None else raw_to_canonical
        if transform is None:
            raise ValueError("no raw_to_canonical transform to map keypoints with")
        return {k: transform_points(transform, v[None])[0] for k, v in self.keypoints.items()}


def sidecar_path(mesh_path: Path) -> Path:
    return Path(mesh_path).with_suffix(SIDECAR_SUFFIX)


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 homogeneous transform to an (N, 3) array."""
    points = np.asarray(points, dtype=float)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def _finite_vector(path: Path, name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if isinstance(value, list) else None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise MeshInputError(path, f"keypoint {name!r} must be three finite numbers")
    return arr


def parse_sidecar(path: Path, data: Any) -> MeshSidecar:
    """Validate a decoded sidecar; raise ``MeshInputError`` naming ``path`` on the first problem."""
    if not isinstance(data, dict):
        raise MeshInputError(path, "sidecar must be a JSON object")
    keypoints_raw = data.get("keypoints", {})
    if not isinstance(keypoints_raw, dict):
        raise MeshInputError(path, "'keypoints' must be an object of name to [x, y, z]")
    keypoints = {str(k): _finite_vector(path, str(k), v) for k, v in keypoints_raw.items()}
    transform = data.get("raw_to_canonical")
    matrix = None
    if transform is not None:
        try:
            matrix = np.asarray(transform, dtype=float)
        except (TypeError, ValueError):
            matrix = None
        if matrix is None or matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise MeshInputError(path, "'raw_to_canonical' must be a finite 4x4 matrix")
        if not np.allclose(matrix[3], [0, 0, 0, 1]) or abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
            raise MeshInputError(path, "'raw_to_canonical' is not an invertible affine transform")
    category = data.get("category")
    if category is not None and not isinstance(category, str):
        raise MeshInputError(path, "'category' must be a string")
    generator = data.get("generator")
    return MeshSidecar(category=category, keypoints=keypoints, raw_to_canonical=matrix, generator=generator)


def read_sidecar(path: Path) -> MeshSidecar:
    """Read a sidecar file (``path`` is the JSON file itself)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"), parse_constant=_reject_constant)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError) as exc:
        raise MeshInputError(path, f"unreadable sidecar JSON ({_short(exc)})") from None
    return parse_sidecar(path, data)


def read_sidecar_for(mesh_path: Path) -> MeshSidecar | None:
    """The sidecar beside ``mesh_path``, or ``None`` if there is none."""
    path = sidecar_path(mesh_path)
    return read_sidecar(path) if path.exists() else None


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not allowed")


def _short(exc: Exception) -> str:
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text[:120]


def is_similarity(matrix: np.ndarray, tol: float = 1e-6) -> bool:
    """True if the upper 3x3 is a rotation times a positive uniform scale."""
    linear = np.asarray(matrix, dtype=float)[:3, :3]
    scale = abs(np.linalg.det(linear)) ** (1 / 3)
    if scale == 0 or not math.isfinite(scale):
        return False
    rot = linear / scale
    return bool(np.allclose(rot @ rot.T, np.eye(3), atol=tol * 1e3) and np.linalg.det(rot) > 0)
