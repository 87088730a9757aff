"""Pose estimators: the seam where a learned 6D pose estimator would replace the geometric one.

An estimator proposes rotations from the raw frame to the category's canonical orientation, each with
a score; canonicalisation takes the best and does translation and metric scale itself. The paper uses
Omni6DPose for teapots and mugs; no learned model can be fetched here, so the default is
``GeometricPoseEstimator``: PCA of area-weighted surface samples plus flat supports and the
symmetry axis for hypotheses, category cues to choose, then a refinement. Register another with
``register_pose_estimator("name", factory)`` and select it by name in the configuration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import trimesh
from scipy.stats import theilslopes

from affordgen_ops.canonicalisation import cues
from affordgen_ops.canonicalisation.geometry import (
    base_normal,
    frame_from,
    mirror_yaw,
    principal_axes,
    refine_revolution_axis,
    revolution_axis,
    rotation_about_z,
    rotation_angle_deg,
    sample_surface,
    support_planes,
    unit,
)
from affordgen_ops.conventions import SYMMETRIES_ABOUT_Z
from affordgen_ops.errors import AffordGenError


@dataclass(frozen=True)
class PoseCandidate:
    """One proposed orientation: ``rotation @ raw_direction`` gives the canonical direction."""

    rotation: np.ndarray  #: (3, 3) proper rotation
    score: float  #: higher is better; only comparable within one estimator's answer
    source: str = ""  #: which hypothesis produced it (for debugging and reports)
    terms: dict[str, float] = field(default_factory=dict)  #: per-cue values behind the score


@runtime_checkable
class PoseEstimator(Protocol):
    """Anything that proposes canonical orientations for a mesh of a category, best first."""

    name: str

    def estimate(self, mesh: trimesh.Trimesh, category: str) -> list[PoseCandidate]: ...


_REGISTRY: dict[str, Callable[[], PoseEstimator]] = {}


def register_pose_estimator(name: str, factory: Callable[[], PoseEstimator]) -> None:
    """Make an estimator selectable by ``name`` (e.g. a learned one wrapped in this Protocol)."""
    _REGISTRY[name] = factory


def get_pose_estimator(name: str) -> PoseEstimator:
    try:
        return _REGISTRY[name]()
    except KeyError:
        known = ", ".join(sorted(_REGISTRY))
        raise AffordGenError(f"unknown pose estimator {name!r} (known: {known})") from None


def pose_estimator_names() -> list[str]:
    return sorted(_REGISTRY)


def symmetry_rotations(category: str) -> list[np.ndarray]:
    """The rotations about canonical z that map the category onto itself (``SYMMETRIES_ABOUT_Z``)."""
    symmetries = SYMMETRIES_ABOUT_Z.get(category, (0.0,))
    if symmetries == "continuous":
        return [rotation_about_z(a) for a in range(0, 360, 5)]
    return [rotation_about_z(float(a)) for a in symmetries]


def rotation_error_deg(estimate: np.ndarray, truth: np.ndarray, category: str) -> float:
    """Angle between two canonical orientations, modulo the category's symmetries about z."""
    return min(rotation_angle_deg(s @ estimate, truth) for s in symmetry_rotations(category))


@dataclass(frozen=True)
class GeometricSettings:
    """Knobs of the geometric estimator."""

    sample_count: int = 4000  #: area-weighted surface samples the cues are measured on
    seed: int = 0  #: sampling seed (the same seed gives the same answer)
    silhouette_samples: int = 8000  #: extra samples (with the vertices) that silhouettes are drawn from
    keep: int = 6  #: distinct candidates returned besides the refined best
    distinct_deg: float = 20.0  #: candidates closer than this to a better one are not returned
    dedup_deg: float = 3.0  #: hypotheses closer than this are merged
    support_fraction: float = 0.02  #: a hull facet with this share of the hull's area is a base candidate


_ROUND_BODIES = ("mug", "teapot", "cup")
_FLAT_LYING = ("knife", "saw")


class GeometricPoseEstimator:
    """Hypothesise orientations from geometry, score them with category cues, refine the best."""

    name = "geometric"

    def __init__(self, settings: GeometricSettings | None = None) -> None:
        self.settings = settings or GeometricSettings()

    # -- public -----------------------------------------------------------------------------
    def estimate(self, mesh: trimesh.Trimesh, category: str) -> list[PoseCandidate]:
        s = self.settings
        sample = sample_surface(mesh, s.sample_count, s.seed)
        dense, _ = trimesh.sample.sample_surface(mesh, s.silhouette_samples, seed=s.seed + 1)
        silhouette = (np.vstack([dense, mesh.vertices]) - sample.centre) / sample.radius
        context = cues.MeshContext(sample, silhouette)
        category_cues = cues.CATEGORY_CUES.get(category, cues.GENERIC_CUES)

        scored = []
        for rotation, source in self._hypotheses(mesh, context, category):
            total, terms = cues.score(cues.Posed(context, rotation), category_cues)
            scored.append(PoseCandidate(rotation, total, source, terms))
        scored.sort(key=lambda c: -c.score)
        leaders: list[PoseCandidate] = []
        for candidate in scored:
            if all(rotation_error_deg(candidate.rotation, c.rotation, category) > s.distinct_deg for c in leaders):
                leaders.append(candidate)
            if len(leaders) == s.keep:
                break

        best = leaders[0]
        refined = self._refine(best.rotation, context, mesh, category)
        total, terms = cues.score(cues.Posed(context, refined), category_cues)
        return [PoseCandidate(refined, total, f"refined {best.source}", terms), *leaders]

    # -- hypotheses -------------------------------------------------------------------------
    def _hypotheses(self, mesh: trimesh.Trimesh, context: cues.MeshContext,
                    category: str) -> list[tuple[np.ndarray, str]]:
        sample = context.sample
        axes, _ = principal_axes(sample.points)
        ups: list[tuple[np.ndarray, str]] = []
        for normal, share in support_planes(mesh, count=6, min_fraction=self.settings.support_fraction):
            ups.append((-normal, f"base {share:.0%}"))
        for i, name in enumerate("abc"):
            ups += [(axes[i], f"pca-{name}+"), (-axes[i], f"pca-{name}-")]
        if category in _ROUND_BODIES:
            axis, _, _ = revolution_axis(sample.points, sample.normals)
            ups += [(axis, "revolution+"), (-axis, "revolution-")]
        ups = _dedup_directions(ups, self.settings.dedup_deg)

        rotations: list[tuple[np.ndarray, str]] = []
        for up, source in ups:
            forwards = self._forward_hypotheses(context, up, category)
            rotations += [(frame_from(up, f), f"{source} / {name}") for f, name in forwards]
        return _dedup_rotations(rotations, self.settings.dedup_deg)

    def _forward_hypotheses(self, context: cues.MeshContext, up: np.ndarray,
                            category: str) -> list[tuple[np.ndarray, str]]:
        sample = context.sample
        base = frame_from(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
        planar = sample.points @ base[:2].T
        axes2, _ = principal_axes(np.column_stack([planar, np.zeros(len(planar))]))
        forwards = []
        for i in range(2):
            direction = axes2[i, 0] * base[0] + axes2[i, 1] * base[1]
            forwards += [(direction, f"planar-{i}+"), (-direction, f"planar-{i}-")]
        if category in _ROUND_BODIES:
            p = cues.Posed(context, base)
            vector, _ = cues.protrusion_vector(p)
            if np.linalg.norm(vector) > 1e-6:
                direction = vector[0] * base[0] + vector[1] * base[1]
                forwards += [(direction, "protrusion+"), (-direction, "protrusion-")]
        return forwards

    # -- refinement -------------------------------------------------------------------------
    def _refine(self, rotation: np.ndarray, context: cues.MeshContext, mesh: trimesh.Trimesh,
                category: str) -> np.ndarray:
        sample = context.sample
        up, forward = rotation[2], rotation[0]
        if category in _FLAT_LYING:
            # lying flat: the normal of the flat sides is the dominant direction of the surface normals
            scatter = sample.normals.T @ sample.normals
            normal = np.linalg.eigh(scatter)[1][:, -1]
            rotation = frame_from(normal if np.dot(normal, up) > 0 else -normal, forward)
            q = sample.points @ rotation.T
            yaw = edge_line_yaw(q) if category == "saw" else handle_yaw(q)
            return rotation_about_z(-yaw) @ rotation
        # a large flat base under the chosen up fixes it exactly; otherwise the symmetry axis does
        base_up, share, flatness = base_normal(mesh, up)
        if share >= 0.03 and flatness >= 0.997:  # a spherical cap 8° wide reaches only 0.995
            up = base_up
        elif category in _ROUND_BODIES:
            up = refine_revolution_axis(sample.points, sample.normals, up)
        rotation = frame_from(up, forward)
        q = sample.points @ rotation.T
        if category in _ROUND_BODIES:
            # the handle (and spout) break the body's symmetry: only they decide the mirror plane
            p = cues.Posed(context, rotation)
            parts = q[p.protrusion]
            yaw = mirror_yaw(parts if len(parts) >= 30 else q, p.axis_xy[0], max_points=3000)
        else:
            planar = q[:, :2] - q[:, :2].mean(axis=0)
            axes2, _ = principal_axes(np.column_stack([planar, np.zeros(len(planar))]))
            yaw = float(np.degrees(np.arctan2(axes2[0, 1], axes2[0, 0])))
            yaw = (yaw + 90.0) % 180.0 - 90.0  # the principal axis nearest to the current x
        return rotation_about_z(-yaw) @ rotation


def handle_yaw(q: np.ndarray, bins: int = 24) -> float:
    """Yaw (degrees) of the handle's axis of a tool lying flat with its handle toward -x.

    The handle is the thick (along z) part at -x; the middle of its outline, bin by bin along x, lies
    on its axis whatever the blade's outline does (a blade's belly tilts the principal axes), and a
    robust (Theil-Sen) line through those middles shrugs off finger grooves and a pommel.
    """
    x = q[:, 0]
    edges = np.linspace(x.min(), x.max(), bins + 1)
    index = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    thickness = np.array([np.ptp(q[index == b, 2]) if (index == b).sum() >= 8 else 0.0 for b in range(bins)])
    thick = thickness >= 0.6 * thickness[: bins // 2].max()
    run = []
    for b in range(bins):  # the contiguous thick run from the -x end, less its first and last bins
        if thick[b]:
            run.append(b)
        elif run:
            break
    run = run[1:-2]  # the butt's rounding, and a bolster or guard where the handle meets the blade
    if len(run) < 3:
        return 0.0
    centres = [0.5 * (edges[b] + edges[b + 1]) for b in run]
    mids = [float(np.mean(np.quantile(q[index == b, 1], [0.02, 0.98]))) for b in run]
    slope = theilslopes(mids, centres)[0]
    return float(np.degrees(np.arctan(slope)))


def edge_line_yaw(q: np.ndarray, bins: int = 30) -> float:
    """Yaw (degrees) of the straight toothed edge of a saw lying flat, teeth toward -y, blade toward +x.

    A saw's teeth run in a straight line whatever its spine and handle do (a closed grip leans, a spine
    tapers): the lowest y of the thin blade, bin by bin along x, with a robust line through it.
    """
    x = q[:, 0]
    edges = np.linspace(x.min(), x.max(), bins + 1)
    index = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    counts = np.bincount(index, minlength=bins)
    thickness = np.array([np.ptp(q[index == b, 2]) if counts[b] >= 8 else np.inf for b in range(bins)])
    finite = thickness[np.isfinite(thickness)]
    thin = [b for b in range(bins) if thickness[b] <= 0.3 * finite.max()] if len(finite) else []
    thin = [b for b in thin if b > bins // 3][1:-1]  # the blade beyond the handle, less the tip's end bin
    if len(thin) < 4:
        return 0.0
    centres = [0.5 * (edges[b] + edges[b + 1]) for b in thin]
    lows = [float(np.quantile(q[index == b, 1], 0.02)) for b in thin]
    return float(np.degrees(np.arctan(theilslopes(lows, centres)[0])))


def _dedup_directions(items: list[tuple[np.ndarray, str]], tol_deg: float) -> list[tuple[np.ndarray, str]]:
    kept: list[tuple[np.ndarray, str]] = []
    cos_tol = np.cos(np.radians(tol_deg))
    for vector, source in items:
        v = unit(vector)
        if all(np.dot(v, k) < cos_tol for k, _ in kept):
            kept.append((v, source))
    return kept


def _dedup_rotations(items: list[tuple[np.ndarray, str]], tol_deg: float) -> list[tuple[np.ndarray, str]]:
    kept: list[tuple[np.ndarray, str]] = []
    stack = np.zeros((len(items), 3, 3))
    min_trace = 1.0 + 2.0 * np.cos(np.radians(tol_deg))  # trace(A^T B) above this: closer than tol
    for rotation, source in items:
        if kept and np.any(np.einsum("kij,ij->k", stack[: len(kept)], rotation) > min_trace):
            continue
        stack[len(kept)] = rotation
        kept.append((rotation, source))
    return kept


register_pose_estimator("geometric", GeometricPoseEstimator)
