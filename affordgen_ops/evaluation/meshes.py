"""A mesh to evaluate on, as the simulator takes it: with ground-truth keypoints when its sidecar has them.

Evaluation scores every rollout by physics (``sim.success.physical_*``). A mesh whose sidecar carries
keypoints -- a generated mesh's, which are the generator's ground truth -- is also scored with those true
points (the keypoint verdict, recorded beside). A mesh without is never scored with transferred points:
it is simulated with no keypoints at all.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from affordgen_ops.conventions import mesh_partition_key
from affordgen_ops.errors import MeshInputError


@dataclass(frozen=True)
class EvaluationMesh:
    name: str  #: unique in the run; the rollout table's folder
    path: Path
    ground_truth: bool  #: the sidecar's keypoints are the mesh's truth


def mesh_names(paths: list[Path]) -> list[str]:
    """Unique, path-safe names: the partition key of the file name, and a hash of its path where two collide."""
    keys = [mesh_partition_key(Path(p).name) for p in paths]
    return [k if keys.count(k) == 1 else f"{k}-{hashlib.sha256(str(Path(p).resolve()).encode()).hexdigest()[:8]}"
            for k, p in zip(keys, paths, strict=True)]


def evaluation_asset(mesh: EvaluationMesh, category: str, cache_dir: Path | None = None):
    """The ``ObjectAsset`` of ``mesh``: canonicalised (sidecar transform if any), cached; keypoints only if true."""
    from affordgen_ops.sidecar import read_sidecar_for, sidecar_path
    from affordgen_ops.sim.assets import ObjectAsset, asset_from_mesh_file, default_cache_dir, raw_to_canonical

    path = Path(mesh.path)
    if not path.is_file():
        raise MeshInputError(path, "file not found")
    sidecar = read_sidecar_for(path)
    if sidecar is not None and sidecar.category not in (None, category):
        raise MeshInputError(sidecar_path(path), f"a {sidecar.category}, not a {category}")
    if sidecar is not None and sidecar.keypoints:
        asset = asset_from_mesh_file(path, category, cache_dir=cache_dir)
        return ObjectAsset(category, asset.mesh_path, asset.keypoints, name=mesh.name,
                           decomposition=asset.decomposition)
    from affordgen_ops.meshes.io import content_hash, load_mesh
    from affordgen_ops.storage import write_bytes_atomic

    raw = load_mesh(path)
    canonical = raw.copy()
    canonical.apply_transform(raw_to_canonical(raw, category, sidecar))
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    out = root / category / f"{path.stem}-{content_hash(path)[:12]}-physics" / "mesh.obj"
    if not out.exists():
        write_bytes_atomic(out, canonical.export(file_type="obj").encode())
    return ObjectAsset(category, out, {}, name=mesh.name)


def has_ground_truth(path: Path) -> bool:
    from affordgen_ops.sidecar import read_sidecar_for

    sidecar = read_sidecar_for(Path(path))
    return bool(sidecar is not None and sidecar.keypoints)
