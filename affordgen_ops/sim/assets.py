"""The mesh a task environment simulates: a canonical mesh file plus its keypoints.

Every task accepts any mesh of its category through an ``ObjectAsset``: the mesh file in the
category's canonical frame (metres, z up, resting on z = 0) and the named keypoints in that frame.
A mesh file in its raw frame (a library file, a user's file) is put into the canonical frame first,
with the ground-truth ``raw_to_canonical`` of its sidecar when it has one and by canonicalisation
otherwise, and written to a cache folder so that its convex decomposition can sit beside it. The
decomposition itself is cached by content (``sim.convex.collision_cache_dir``): the same mesh written to
another folder, by another command or process, reads it instead of running CoACD again.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from affordgen_ops.conventions import BUNDLED_MESH_LIBRARY, KEYPOINTS, MANIPULATED_CATEGORIES, default_source_key
from affordgen_ops.errors import AffordGenError, MeshInputError
from affordgen_ops.sim.convex import DecompositionConfig, default_decomposition
from affordgen_ops.storage import write_bytes_atomic, write_json_atomic

PROJECT_ROOT = Path(__file__).resolve().parents[2]

#: Mass given to each category's object (kg): light, as a thin-walled real one, whatever the mesh's volume.
DEFAULT_MASS_KG: dict[str, float] = {
    "teapot": 0.12,
    "mug": 0.15,
    "knife": 0.08,
    "saw": 0.15,
    "handbag": 0.25,
    "shoe": 0.25,
}

#: How far a keypoint may lie from its mesh's bounding box before it is called inconsistent (metres).
KEYPOINT_BOX_MARGIN_M = 0.02


@dataclass(frozen=True)
class ObjectAsset:
    """A mesh of a manipulated category, ready to simulate."""

    category: str
    mesh_path: Path  #: canonical-frame mesh file, metres
    keypoints: dict[str, np.ndarray] = field(hash=False, compare=False)  #: canonical frame
    name: str = ""  #: e.g. the mesh's partition key; shown in names and records
    mass_kg: float | None = None  #: None: the category's default
    #: None: the category's default (``sim.convex.default_decomposition``), set on creation
    decomposition: DecompositionConfig | None = None

    def __post_init__(self) -> None:
        if self.decomposition is None:
            object.__setattr__(self, "decomposition", default_decomposition(self.category))

    @property
    def mass(self) -> float:
        return self.mass_kg if self.mass_kg is not None else DEFAULT_MASS_KG[self.category]

    @property
    def identity(self) -> str:
        """Changes whenever the simulated object would: file bytes, keypoints, mass or decomposition."""
        digest = hashlib.sha256(Path(self.mesh_path).read_bytes())
        for k in sorted(self.keypoints):
            digest.update(k.encode() + np.asarray(self.keypoints[k], dtype=np.float64).tobytes())
        digest.update(repr((self.mass, self.decomposition)).encode())
        return digest.hexdigest()[:16]

    def keypoint(self, name: str) -> np.ndarray:
        if name not in self.keypoints:
            raise AffordGenError(f"{Path(self.mesh_path).name}: keypoint {name!r} is missing")
        return np.asarray(self.keypoints[name], dtype=float)

    def load_mesh(self) -> trimesh.Trimesh:
        return trimesh.load(self.mesh_path, force="mesh", process=False)


def validate_keypoints(path: Path, category: str, keypoints: dict[str, np.ndarray], mesh: trimesh.Trimesh) -> None:
    """Raise ``MeshInputError`` unless every keypoint of ``category`` is present, finite and on the mesh's box."""
    missing = [k for k in KEYPOINTS[category] if k not in keypoints]
    if missing:
        raise MeshInputError(path, f"keypoints missing for a {category}: {', '.join(missing)}")
    lo, hi = mesh.bounds
    for name in KEYPOINTS[category]:
        point = np.asarray(keypoints[name], dtype=float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise MeshInputError(path, f"keypoint {name!r} must be three finite numbers")
        if np.any(point < lo - KEYPOINT_BOX_MARGIN_M) or np.any(point > hi + KEYPOINT_BOX_MARGIN_M):
            raise MeshInputError(
                path,
                f"keypoint {name!r} at {np.round(point, 3).tolist()} lies off the mesh "
                f"(canonical bounds {np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()})",
            )


def asset_from_canonical(
    mesh_path: Path,
    category: str,
    keypoints: dict[str, np.ndarray],
    name: str = "",
    decomposition: DecompositionConfig | None = None,
) -> ObjectAsset:
    """An asset from a mesh already in the canonical frame (e.g. the canonical-mesh store's ``mesh.obj``)."""
    mesh_path = Path(mesh_path)
    if category not in MANIPULATED_CATEGORIES:
        raise AffordGenError(
            f"unknown manipulated category {category!r} (expected one of {', '.join(MANIPULATED_CATEGORIES)})"
        )
    from affordgen_ops.meshes.io import load_mesh

    mesh = load_mesh(mesh_path)
    keypoints = {k: np.asarray(v, dtype=float) for k, v in keypoints.items()}
    validate_keypoints(mesh_path, category, keypoints, mesh)
    return ObjectAsset(category, mesh_path, keypoints, name=name or mesh_path.stem, decomposition=decomposition)


def default_cache_dir() -> Path:
    """Where canonicalised copies of raw mesh files (and a copy of their hulls) go: ``<storage>/sim_objects``.

    The hulls' own cache, shared by every folder, is ``sim.convex.collision_cache_dir()``."""
    root = os.environ.get("AFFORDGEN_STORAGE_ROOT")
    return (Path(root) if root else PROJECT_ROOT / "storage") / "sim_objects"


def raw_to_canonical(mesh: trimesh.Trimesh, category: str, sidecar) -> np.ndarray:
    """The 4x4 raw-to-canonical transform: the sidecar's where it gives one, else canonicalisation's."""
    if sidecar is not None and sidecar.raw_to_canonical is not None:
        return np.asarray(sidecar.raw_to_canonical, dtype=float)
    from affordgen_ops.canonicalisation import canonicalize

    return np.asarray(canonicalize(mesh, category).raw_to_canonical, dtype=float)


def asset_from_mesh_file(
    mesh_path: Path,
    category: str,
    cache_dir: Path | None = None,
    keypoints: dict[str, np.ndarray] | None = None,
    decomposition: DecompositionConfig | None = None,
) -> ObjectAsset:
    """An asset from a mesh file in its raw frame: canonicalised (sidecar transform if any) and cached.

    Keypoints come from ``keypoints`` (canonical frame) when given, else from the file's sidecar (raw
    frame, mapped by the same transform as the mesh); a mesh with neither cannot be simulated by a task
    that needs its affording and function points, and is refused.
    """
    from affordgen_ops.meshes.io import content_hash, load_mesh
    from affordgen_ops.sidecar import read_sidecar_for, sidecar_path, transform_points

    mesh_path = Path(mesh_path)
    if category not in MANIPULATED_CATEGORIES:
        raise AffordGenError(
            f"unknown manipulated category {category!r} (expected one of {', '.join(MANIPULATED_CATEGORIES)})"
        )
    mesh = load_mesh(mesh_path)
    sidecar = read_sidecar_for(mesh_path)
    if sidecar is not None and sidecar.category not in (None, category):
        raise MeshInputError(sidecar_path(mesh_path), f"sidecar says category {sidecar.category!r}, not {category!r}")
    transform = raw_to_canonical(mesh, category, sidecar)
    canonical = mesh.copy()
    canonical.apply_transform(transform)
    if keypoints is None:
        if sidecar is None or not sidecar.keypoints:
            raise MeshInputError(
                mesh_path, "no keypoints: give them in a sidecar (raw frame) or as canonical-frame keypoints"
            )
        keypoints = {k: transform_points(transform, v[None])[0] for k, v in sidecar.keypoints.items()}
    digest = content_hash(mesh_path, sidecar_path(mesh_path))[:12]
    out_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    out = out_dir / category / f"{mesh_path.stem}-{digest}" / "mesh.obj"
    if not out.exists():
        write_bytes_atomic(out, canonical.export(file_type="obj").encode())
        write_json_atomic(
            out.with_name("canonical.json"),
            {
                "source": str(mesh_path),
                "raw_to_canonical": transform.tolist(),
                "keypoints": {k: np.asarray(v, dtype=float).tolist() for k, v in keypoints.items()},
            },
        )
    return asset_from_canonical(out, category, keypoints, name=mesh_path.stem, decomposition=decomposition)


def library_mesh_path(category: str, library: Path | None = None) -> Path:
    """The bundled library's designated source mesh file of ``category`` (``conventions.default_source_key``)."""
    root = Path(library) if library is not None else PROJECT_ROOT / BUNDLED_MESH_LIBRARY
    return root / category / f"{default_source_key(category)}.obj"


def source_asset(
    category: str,
    library: Path | None = None,
    cache_dir: Path | None = None,
    decomposition: DecompositionConfig | None = None,
) -> ObjectAsset:
    """The source mesh of ``category``: index 000 of the bundled library, canonicalised by its sidecar.

    When the library does not hold it (a fresh checkout before ``affordgen meshes generate``), the
    category's generator at seed 0 gives the same kind of mesh with ground-truth keypoints.
    """
    path = library_mesh_path(category, library)
    if path.exists():
        return asset_from_mesh_file(path, category, cache_dir=cache_dir, decomposition=decomposition)
    return generated_asset(category, 0, cache_dir if cache_dir is not None else default_cache_dir(), decomposition)


def generated_asset(
    category: str, seed: int, out_dir: Path, decomposition: DecompositionConfig | None = None
) -> ObjectAsset:
    """The generator's mesh of ``category`` at ``seed`` (canonical frame, true keypoints), written to ``out_dir``."""
    from affordgen_ops.meshes.generators import generate

    out = Path(out_dir) / category / f"generated_{seed:03d}" / "mesh.obj"
    record = out.with_name("keypoints.json")
    if not (out.exists() and record.exists()):
        generated = generate(category, seed)
        write_bytes_atomic(out, generated.mesh.export(file_type="obj").encode())
        write_json_atomic(record, {k: np.asarray(v, dtype=float).tolist() for k, v in generated.keypoints.items()})
    import json

    keypoints = {k: np.asarray(v, dtype=float) for k, v in json.loads(record.read_text()).items()}
    return asset_from_canonical(
        out, category, keypoints, name=f"{category}_generated_{seed:03d}", decomposition=decomposition
    )


def generated_assets(category: str, count: int, out_dir: Path, first_seed: int) -> list[ObjectAsset]:
    """``count`` generated meshes of ``category`` from ``first_seed`` on, skipping the seeds the generator
    refuses (at most ten seeds tried per mesh): the benchmarks' fixed, reproducible mesh sets."""
    from affordgen_ops.meshes.generators import GeneratorError

    assets, seed = [], first_seed
    while len(assets) < count and seed < first_seed + 10 * count:
        with contextlib.suppress(GeneratorError):
            assets.append(generated_asset(category, seed, out_dir))
        seed += 1
    return assets


def fixture_asset(
    category: str, out_dir: Path, decomposition: DecompositionConfig | None = None
) -> ObjectAsset:
    """The stand-in shape of ``affordgen_ops.sim.fixtures`` written to ``out_dir``, as an asset."""
    from affordgen_ops.sim.fixtures import fixture

    fx = fixture(category)
    out = Path(out_dir) / category / "mesh.obj"
    if not out.exists():
        write_bytes_atomic(out, fx.mesh.export(file_type="obj").encode())
    return asset_from_canonical(out, category, fx.keypoints, name=f"fixture_{category}", decomposition=decomposition)
