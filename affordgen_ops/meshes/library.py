"""Write generated meshes as a library arrives in the wild: each in a random raw pose, with a sidecar.

Downloads and 3D generative models hand meshes over in any orientation, offset and unit, so the
generated library is written the same way: the mesh file in a random RAW frame (a similarity of the
canonical one) and, beside it, the sidecar (``affordgen_ops.sidecar``) with the keypoints in that raw
frame and ``raw_to_canonical``, the ground truth canonicalisation is scored against.

``generate_library(category, count, seed, out_dir)`` writes ``{category}_{i:03d}.obj`` (+ ``.json``);
the same arguments always give byte-identical files. Shoes come in pairs: even indices are left shoes,
the next odd index the right shoe of the same shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from affordgen_ops.conventions import CATEGORIES, MESH_EXTENSIONS
from affordgen_ops.errors import AffordGenError
from affordgen_ops.meshes.generators import GeneratedMesh, generate
from affordgen_ops.sidecar import MeshSidecar, sidecar_path, transform_points
from affordgen_ops.storage import write_bytes_atomic, write_json_atomic

#: Units a download may come in: name -> file units per metre.
UNITS: dict[str, float] = {"m": 1.0, "dm": 10.0, "cm": 100.0, "mm": 1000.0, "in": 39.37}
#: How raw poses are drawn: "units" (a random unit, as downloads arrive) or "unit_box" (scaled into
#: [-1, 1]^3, as a generative model hands a mesh over).
RAW_STYLES = ("units", "unit_box")
#: Nominal object size used for the random offset when no geometry is given (m).
_NOMINAL_SIZE_M = 0.3


@dataclass(frozen=True)
class RawPose:
    """A canonical->raw similarity and how it was drawn (recorded in the sidecar)."""

    canonical_to_raw: np.ndarray
    style: str
    unit: str | None
    scale: float


def random_raw_pose(rng: np.random.Generator, style: str = "units", points: np.ndarray | None = None) -> RawPose:
    """Draw a raw pose: a uniformly random rotation in SO(3), then a unit or unit-box scale and an offset.

    ``points`` (canonical vertices) size the offset (a few object sizes) and, for ``unit_box``, the
    scale that makes the raw bounding box fit [-1, 1]^3 (centred on the origin).
    """
    if style not in RAW_STYLES:
        raise AffordGenError(f"unknown raw style {style!r} (expected one of {', '.join(RAW_STYLES)})")
    rotation = Rotation.random(rng=rng).as_matrix()
    transform = np.eye(4)
    if style == "units":
        unit = str(rng.choice(list(UNITS)))
        scale = UNITS[unit]
        size = _NOMINAL_SIZE_M if points is None else float(np.linalg.norm(np.ptp(np.asarray(points), axis=0)))
        offset = rng.uniform(-3.0, 3.0, size=3) * size * scale
        transform[:3, :3] = scale * rotation
        transform[:3, 3] = offset
        return RawPose(transform, style, unit, scale)
    if points is None:
        raise AffordGenError("a unit_box raw pose needs the mesh's points to fit the box")
    rotated = np.asarray(points, dtype=float) @ rotation.T
    lo, hi = rotated.min(axis=0), rotated.max(axis=0)
    scale = 2.0 / float(np.max(hi - lo))
    transform[:3, :3] = scale * rotation
    transform[:3, 3] = -scale * (lo + hi) / 2.0
    return RawPose(transform, style, None, scale)


def random_raw_transform(
    rng: np.random.Generator, style: str = "units", points: np.ndarray | None = None
) -> np.ndarray:
    """The 4x4 canonical->raw similarity of ``random_raw_pose``."""
    return random_raw_pose(rng, style, points).canonical_to_raw


def write_generated(
    gen: GeneratedMesh,
    out_path: Path,
    rng: np.random.Generator | None = None,
    style: str = "units",
    raw_pose: bool = True,
) -> Path:
    """Write ``gen`` in a random raw frame (or the canonical one) and its sidecar beside it, atomically.

    The format follows ``out_path``'s suffix (``.obj`` when it has none). Without ``rng`` the raw pose
    derives from the mesh's seed. The sidecar is written first, so a reader that sees the mesh file
    also sees its ground truth.
    """
    out_path = Path(out_path)
    if not out_path.suffix:
        out_path = out_path.with_suffix(".obj")
    ext = out_path.suffix.lower().lstrip(".")
    if ext not in MESH_EXTENSIONS:
        raise AffordGenError(f"{out_path.name}: cannot write '.{ext}' (expected one of {', '.join(MESH_EXTENSIONS)})")
    if raw_pose:
        if rng is None:
            rng = np.random.default_rng(np.random.SeedSequence([abs(int(gen.seed)), 0x7261_7700]))
        pose = random_raw_pose(rng, style, gen.mesh.vertices)
    else:
        pose = RawPose(np.eye(4), "canonical", "m", 1.0)
    transform = pose.canonical_to_raw
    raw = trimesh.Trimesh(transform_points(transform, gen.mesh.vertices), np.asarray(gen.mesh.faces), process=False)
    generator: dict[str, object] = {
        "family": gen.category,
        "seed": int(gen.seed),
        "params": dict(gen.params),
        "raw_style": pose.style,
        "raw_scale": float(pose.scale),
    }
    if pose.unit is not None:
        generator["raw_unit"] = pose.unit
    sidecar = MeshSidecar(
        category=gen.category,
        keypoints={k: transform_points(transform, v[None])[0] for k, v in gen.keypoints.items()},
        raw_to_canonical=np.linalg.inv(transform),
        generator=generator,
    )
    payload = _export(raw, ext)
    write_json_atomic(sidecar_path(out_path), sidecar.to_json())
    write_bytes_atomic(out_path, payload)
    return out_path


def _export(mesh: trimesh.Trimesh, ext: str) -> bytes:
    """File bytes; OBJ with enough decimals for ~1e-6 of the object's size and no volatile header."""
    if ext == "obj":
        diagonal = float(np.linalg.norm(mesh.extents)) or 1.0
        digits = int(np.clip(6 - np.floor(np.log10(diagonal)), 3, 10))
        text = trimesh.exchange.obj.export_obj(
            mesh, include_normals=False, include_color=False, include_texture=False, digits=digits, header=None
        )
        return text.encode("utf-8")
    data = mesh.export(file_type=ext)
    return data.encode("utf-8") if isinstance(data, str) else bytes(data)


def library_seed(seed: int, index: int) -> int:
    """The generator seed of library entry ``index``: independent per index, fixed by (seed, index)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def library_entry(category: str, seed: int, index: int) -> GeneratedMesh:
    """Library entry ``index`` of ``category`` (shoes: even index left, odd index the right twin)."""
    if category == "shoe":
        side = "left" if index % 2 == 0 else "right"
        return generate(category, library_seed(seed, index // 2), overrides={"side": side})
    return generate(category, library_seed(seed, index))


def library_path(out_dir: Path, category: str, index: int) -> Path:
    return Path(out_dir) / f"{category}_{index:03d}.obj"


def write_library_entry(category: str, seed: int, index: int, out_dir: Path, style: str = "units") -> Path:
    """Generate and write entry ``index``; its raw pose derives from (seed, index)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 0x7261_7700]))
    return write_generated(library_entry(category, seed, index), library_path(out_dir, category, index), rng, style)


def check_library_args(category: str, count: int, seed: int, start_index: int, style: str) -> None:
    """Reject impossible requests up front, before anything is written."""
    if category not in CATEGORIES:
        raise AffordGenError(f"unknown category {category!r} (expected one of {', '.join(CATEGORIES)})")
    if count < 0 or start_index < 0 or seed < 0:
        raise AffordGenError("count, seed and start index must be non-negative")
    if style not in RAW_STYLES:
        raise AffordGenError(f"unknown raw style {style!r} (expected one of {', '.join(RAW_STYLES)})")


def generate_library(
    category: str, count: int, seed: int, out_dir: Path, start_index: int = 0, style: str = "units"
) -> list[Path]:
    """Write ``count`` meshes ``{category}_{i:03d}.obj`` (+ sidecars) into ``out_dir``; deterministic."""
    check_library_args(category, count, seed, start_index, style)
    return [write_library_entry(category, seed, i, out_dir, style) for i in range(start_index, start_index + count)]
