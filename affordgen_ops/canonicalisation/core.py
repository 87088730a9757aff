"""Bring a raw mesh into its category's canonical frame: orientation, metric scale, resting pose.

``canonicalize(mesh, category)`` repairs what trimesh can (merged vertices, consistent winding and
normals, single-triangle holes), asks a pose estimator for the orientation, picks the unit, and puts
the object on z = 0 with its footprint centred. The answer keeps the 4x4 ``raw_to_canonical``
similarity and the figures a person needs to trust it: the candidates' scores and margin, whether
the mesh is watertight, how many pieces it has.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from affordgen_ops.canonicalisation.estimators import PoseCandidate, get_pose_estimator, rotation_error_deg
from affordgen_ops.canonicalisation.scale import UNITS, looks_unit_box, pick_unit
from affordgen_ops.conventions import CATEGORIES, SIZE_RANGES, SizeRange
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sidecar import MeshSidecar, transform_points
from affordgen_ops.storage import write_bytes_atomic

#: Candidates closer than this (modulo the category's symmetries) to the chosen one do not count as
#: rivals when the confidence margin is computed.
RIVAL_MIN_DEG = 30.0


@dataclass(frozen=True)
class CanonicalisationConfig:
    """How to canonicalise: which pose estimator, which size ranges and units decide the scale."""

    estimator: str = "geometric"
    size_ranges: Mapping[str, SizeRange] = field(default_factory=lambda: dict(SIZE_RANGES))
    units: tuple[tuple[str, float], ...] = UNITS
    detect_unit_box: bool = True  #: a mesh spanning exactly [-1, 1] gets the nominal size, not a unit
    repair: bool = True

    def size_range(self, category: str) -> SizeRange:
        try:
            return self.size_ranges[category]
        except KeyError:
            raise AffordGenError(f"no size range for category {category!r}") from None

    def with_size_range(self, category: str, min_m: float | None = None,
                        max_m: float | None = None) -> CanonicalisationConfig:
        """A copy whose range for ``category`` has the given bounds (``None`` keeps the default's)."""
        current = self.size_range(category)
        low = current.min_m if min_m is None else float(min_m)
        high = current.max_m if max_m is None else float(max_m)
        if not 0 < low < high:
            raise AffordGenError(f"size range for {category} must satisfy 0 < min < max, got {low}..{high}")
        return replace(self, size_ranges={**self.size_ranges, category: SizeRange(low, high)})


@dataclass(frozen=True)
class MeshQuality:
    """What a person checks before trusting a canonical mesh."""

    watertight: bool  #: after repair
    watertight_before_repair: bool
    repaired: bool  #: repair changed the mesh (merged vertices, flipped faces, filled holes)
    components: int  #: connected pieces
    faces: int
    bbox_diagonal_m: float
    extents_m: tuple[float, float, float]


@dataclass
class CanonicalResult:
    """A mesh in its category's canonical frame and how it got there."""

    category: str
    mesh: trimesh.Trimesh  #: canonical frame, metres, resting on z = 0, footprint centred
    raw_to_canonical: np.ndarray  #: 4x4 similarity: ``canonical = scale * R @ raw + offset``
    rotation: np.ndarray  #: (3, 3) the R above
    scale: float  #: metres per raw unit
    unit: str  #: the unit picked, or "nominal" when the mesh was scaled to the category's nominal size
    confidence: float  #: score margin between the chosen orientation and its best rival
    candidates: list[PoseCandidate]  #: best first; the first is the chosen (refined) one
    quality: MeshQuality
    estimator: str
    seconds: float

    def summary(self, top: int = 5) -> dict[str, Any]:
        """JSON-ready figures: transform, scale, unit, quality, confidence and the leading candidates."""
        q = self.quality
        return {
            "category": self.category,
            "raw_to_canonical": (np.round(self.raw_to_canonical, 12) + 0.0).tolist(),
            "scale": float(self.scale),
            "unit": self.unit,
            "confidence": round(float(self.confidence), 4),
            "estimator": self.estimator,
            "watertight": q.watertight,
            "watertight_before_repair": q.watertight_before_repair,
            "repaired": q.repaired,
            "components": q.components,
            "faces": q.faces,
            "bbox_diagonal_m": round(q.bbox_diagonal_m, 6),
            "extents_m": [round(e, 6) for e in q.extents_m],
            "seconds": round(self.seconds, 3),
            "candidates": [
                {"score": round(c.score, 4), "source": c.source,
                 "degrees_from_chosen": round(rotation_error_deg(c.rotation, self.rotation, self.category), 2),
                 "terms": c.terms}
                for c in self.candidates[:top]
            ],
        }


def repair_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, bool, bool]:
    """Merge vertices, make winding and normals consistent, fill single-triangle/quad holes.

    Returns (repaired copy, watertight before, whether anything changed). Open surfaces and loose
    pieces stay as they are: real meshes have them and canonicalisation does not need watertightness.
    """
    fixed = mesh.copy()
    before_faces = np.asarray(mesh.faces).copy()
    before_vertices = len(mesh.vertices)
    fixed.merge_vertices()
    watertight_before = bool(fixed.is_watertight)
    trimesh.repair.fix_winding(fixed)
    trimesh.repair.fix_normals(fixed, multibody=True)
    trimesh.repair.fill_holes(fixed)
    changed = len(fixed.vertices) != before_vertices or fixed.faces.shape != before_faces.shape
    changed = changed or not np.array_equal(fixed.faces, before_faces)
    return fixed, watertight_before, bool(changed)


def similarity(rotation: np.ndarray, scale: float, offset: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = scale * rotation
    matrix[:3, 3] = offset
    return matrix


def canonicalize(mesh: trimesh.Trimesh, category: str, config: CanonicalisationConfig | None = None) -> CanonicalResult:
    """The mesh in ``category``'s canonical frame (see ``conventions.CANONICAL_DIRECTION``)."""
    config = config or CanonicalisationConfig()
    if category not in CATEGORIES:
        raise AffordGenError(f"unknown category {category!r} (expected one of {', '.join(CATEGORIES)})")
    start = time.perf_counter()
    if config.repair:
        work, watertight_before, repaired = repair_mesh(mesh)
    else:
        work, watertight_before, repaired = mesh.copy(), bool(mesh.is_watertight), False
    estimator = get_pose_estimator(config.estimator)
    candidates = estimator.estimate(work, category)
    if not candidates:
        raise AffordGenError(f"pose estimator {config.estimator!r} proposed no orientation for this {category}")
    rotation = np.asarray(candidates[0].rotation, dtype=float)

    rotated = np.asarray(work.vertices) @ rotation.T
    extent_raw = rotated.max(axis=0) - rotated.min(axis=0)
    force_nominal = config.detect_unit_box and looks_unit_box(np.asarray(mesh.vertices))
    choice = pick_unit(float(np.linalg.norm(extent_raw)), config.size_range(category), config.units, force_nominal)
    scaled = rotated * choice.scale
    lo, hi = scaled.min(axis=0), scaled.max(axis=0)
    offset = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    transform = similarity(rotation, choice.scale, offset)

    canonical = work.copy()
    canonical.apply_transform(transform)
    extents = canonical.extents
    quality = MeshQuality(
        watertight=bool(canonical.is_watertight),
        watertight_before_repair=watertight_before,
        repaired=repaired,
        components=int(canonical.body_count),
        faces=len(canonical.faces),
        bbox_diagonal_m=float(np.linalg.norm(extents)),
        extents_m=(float(extents[0]), float(extents[1]), float(extents[2])),
    )
    return CanonicalResult(
        category=category,
        mesh=canonical,
        raw_to_canonical=transform,
        rotation=rotation,
        scale=choice.scale,
        unit=choice.unit,
        confidence=_margin(candidates, category),
        candidates=candidates,
        quality=quality,
        estimator=config.estimator,
        seconds=time.perf_counter() - start,
    )


def _margin(candidates: list[PoseCandidate], category: str) -> float:
    """Score of the chosen candidate minus that of the best one that is really different from it."""
    chosen = candidates[0]
    rivals = [c.score for c in candidates[1:]
              if rotation_error_deg(c.rotation, chosen.rotation, category) > RIVAL_MIN_DEG]
    return float(chosen.score - max(rivals)) if rivals else float(abs(chosen.score))


def write_canonical(result: CanonicalResult, out_dir: Path, stem: str,
                    keypoints_raw: Mapping[str, np.ndarray] | None = None,
                    source: str | None = None, generator: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``<out_dir>/<stem>.obj`` (canonical mesh) and ``<stem>.json`` (sidecar), each atomically.

    The JSON is a sidecar of the written file (``affordgen_ops.sidecar``): its frame *is* canonical, so
    its ``raw_to_canonical`` is the identity and its keypoints are the raw ones mapped into the
    canonical frame; the transform from the source file sits under ``canonicalisation``.
    """
    out_dir = Path(out_dir)
    keypoints = {k: transform_points(result.raw_to_canonical, np.asarray(v, dtype=float)[None])[0]
                 for k, v in (keypoints_raw or {}).items()}
    sidecar = MeshSidecar(category=result.category, keypoints=keypoints, raw_to_canonical=np.eye(4),
                          generator=generator)
    record = sidecar.to_json()
    record["canonicalisation"] = {"source": source, **result.summary()}
    obj_bytes = trimesh.exchange.obj.export_obj(result.mesh, include_normals=False, include_color=False,
                                                include_texture=False).encode()
    json_bytes = (json.dumps(record, indent=2, sort_keys=True) + "\n").encode()
    mesh_path, json_path = out_dir / f"{stem}.obj", out_dir / f"{stem}.json"
    write_bytes_atomic(mesh_path, obj_bytes)
    try:
        write_bytes_atomic(json_path, json_bytes)
    except BaseException:
        mesh_path.unlink(missing_ok=True)
        raise
    return mesh_path, json_path


def canonicalize_file_for_store(mesh: trimesh.Trimesh, category: str, estimator: str = "geometric",
                                size_range: tuple[float | None, float | None] = (None, None)
                                ) -> tuple[CanonicalResult, dict[str, Any]]:
    """Adapter for ``canonical_store``: canonicalise with an optional size-range override, with its summary."""
    config = CanonicalisationConfig(estimator=estimator)
    if size_range != (None, None):
        config = config.with_size_range(category, *size_range)
    result = canonicalize(mesh, category, config)
    return result, result.summary()
