"""Carry a source mesh's named keypoints onto a target mesh, both in their canonical frames (paper,
"Semantic Correspondence on 3D Meshes").

The method, as the paper states it: render source and target from the same ``n`` camera poses (one
renderer used the same way for both, each framed on its own bounding sphere), turn every image into a
dense feature map, take the ``m`` surface points nearest the source keypoint, project each into each view
where it is visible, find the target pixel of highest cosine similarity, unproject it with the target's
depth, and average the candidates weighted by their similarity. Two additions, each measured
(docs/correspondence.md): every vote carries its neighbour's offset to the keypoint and the average keeps the
votes near its densest cluster, within a category weighted also by agreement with the canonical position;
then, for keypoints whose patch ICP can place, a fine stage fits the source surface around the keypoint to
the target's by ICP.

Canonical poses can still be off by a symmetry (a flip about the up axis, a mirror), so the source is also
rendered under each candidate flip (``FLIPS``), the match is scored under each, and the best is kept (as
Robo-ABC does with rotated targets). Flipping the source, not the target, means the target's features are
computed once per target whatever the number of flips, and the source's once per source.

Across categories the source is first turned into the target category's canonical frame
(``conventions.category_alignment``, read off the tasks). Everything here is plain numpy/torch;
``transfer_keypoints`` (and ``transfer_canonical`` for stored canonical meshes) is what the CLI and the
Dagster asset call.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
import trimesh
from scipy.spatial.distance import cdist

from affordgen_ops.anchor_fit import (
    AnchorMatches,
    Extremes,
    bounding_extremes,
    fuse,
    local_affine,
    match_anchors,
    vote_covariance,
)
from affordgen_ops.conventions import category_alignment_4x4
from affordgen_ops.errors import AffordGenError
from affordgen_ops.features import FeatureBackend, FeatureMaps, cache_dir, make_backend
from affordgen_ops.rendering import (
    RenderedView,
    ViewRig,
    cameras_toward,
    project,
    render_mesh,
    render_views,
    rig_directions,
    visible,
)
from affordgen_ops.sidecar import transform_points
from affordgen_ops.storage import write_bytes_atomic

#: Bumped when what the source feature cache stores changes meaning.
CACHE_VERSION = 1

#: A transferred keypoint with at least this confidence counts as confident (the benchmark's
#: "confidently wrong" rate counts those more than 10% of the diagonal off).
HIGH_CONFIDENCE = 0.5
#: Categories whose in-category transfers end with the anchors' fit (``placement="anchors"``), chosen by
#: measurement (docs/correspondence.md): a knife's blade_mid and handle_center lie along parts that look the
#: same all along, and the fit beats the vote on every knife keypoint. Teapots and knife -> saw measure worse
#: with the fit. Mugs measure better with it (medians, and mug hanging 84 against 77 of 100) but keep the
#: vote until every mug figure is re-measured with it (docs/correspondence.md, "Placement by measurement").
ANCHOR_PLACEMENT: frozenset[str] = frozenset({"knife"})
#: The version of what each placement computes, for the ``keypoint_correspondences`` asset's code_version: a
#: change to one placement marks stale only the partitions it places ("anchors" 4: anchors whose views
#: disagree, and anchors the fit does not explain, are weighed down; the bounding box's ends join the fit).
PLACEMENT_VERSIONS: dict[str, str] = {"vote": "3", "anchors": "4"}
#: A bounding box's end is the centroid of the vertices this close to it (fraction of the diagonal).
EXTREME_TOLERANCE = 0.005
#: The vote's uncertainty never goes below this (fraction of the target's diagonal) when it meets the fit.
VOTE_FLOOR = 0.005

#: Candidate symmetry flips of the canonical frame (about its origin, which the footprint is centred on).
FLIPS: dict[str, np.ndarray] = {
    "identity": np.diag([1.0, 1.0, 1.0, 1.0]),
    "rot_z_180": np.diag([-1.0, -1.0, 1.0, 1.0]),
    "mirror_y": np.diag([1.0, -1.0, 1.0, 1.0]),
    "rot_z_180_mirror_y": np.diag([-1.0, 1.0, 1.0, 1.0]),
}


def _axis_rotations() -> dict[str, np.ndarray]:
    """The 24 rotations that map axes onto axes, named by where x, y, z go (``rot_+z+y-x``: x to +z ...)."""
    import itertools

    out: dict[str, np.ndarray] = {}
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            linear = np.zeros((3, 3))
            for source_axis, (target_axis, sign) in enumerate(zip(perm, signs, strict=True)):
                linear[target_axis, source_axis] = sign
            if np.linalg.det(linear) < 0:
                continue
            name = "rot_" + "".join(("+" if sign > 0 else "-") + "xyz"[t] for t, sign in zip(perm, signs, strict=True))
            matrix = np.eye(4)
            matrix[:3, :3] = linear
            same = [k for k, v in FLIPS.items() if np.array_equal(v, matrix)]
            out[same[0] if same else name] = matrix
    return out


#: Across categories the canonical frames need not agree at all (a mug's handle points along +x, a handbag's
#: up): a pair no task relates (``alignment_name`` is None) tries every axis-aligned rotation of the source.
AXIS_ROTATIONS: dict[str, np.ndarray] = _axis_rotations()
#: Named candidate sets for ``CorrespondenceConfig.flips``.
FLIP_SETS: dict[str, tuple[str, ...]] = {"symmetry": tuple(FLIPS), "rotations": tuple(AXIS_ROTATIONS)}


def alignment_name(source_category: str, target_category: str) -> str | None:
    """The ``FLIPS``/``AXIS_ROTATIONS`` name of ``conventions.category_alignment`` for a pair (the single source
    of how one category's canonical frame sits in another's, from ``TASKS``), or None when no task relates them.

    The source is turned by it before any flip is tried, so that source and target share one canonical space
    (the paper's premise): teapot -> mug is a half turn about z, mug -> handbag takes x to +z, knife -> saw
    is the identity.
    """
    matrix = category_alignment_4x4(source_category, target_category)
    if matrix is None:
        return None
    for name, candidate in {**FLIPS, **AXIS_ROTATIONS}.items():
        if np.allclose(candidate, matrix):
            return name
    raise AffordGenError(f"alignment of {source_category} onto {target_category} is not an axis rotation")


@dataclass(frozen=True)
class CorrespondenceConfig:
    """Every knob of the transfer; defaults were chosen by measurement (docs/correspondence.md)."""

    backend: str = "dinov2"  #: one of ``affordgen_ops.features.BACKENDS``
    weights: str | None = None  #: checkpoint path for ``dinov2-file``
    layer: int = 9  #: DINOv2 block whose patch tokens are the features (1-12)
    image_size: int = 224  #: rendered image side in pixels (a multiple of 14 for DINOv2)
    n_views: int = 8
    elevations_deg: tuple[float, ...] = (20.0, 50.0)
    fov_deg: float = 40.0
    m_neighbours: int = 30  #: surface points nearest the source keypoint that vote
    surface_samples: int = 10000  #: points sampled evenly on the source surface to pick neighbours from
    match_grid: int = 56  #: features are upsampled to this grid before the argmax (56 at 224: 4 px cells)
    visibility_tolerance: float = 0.01  #: fraction of the bounding-box diagonal
    #: Candidate flips of the source: a set name of ``FLIP_SETS`` or explicit names; ``config_for`` picks
    #: "rotations" for a category pair without an alignment (``alignment_name``).
    flips: tuple[str, ...] | str = "symmetry"
    #: Rotation (a ``FLIPS``/``AXIS_ROTATIONS`` name) taking the source's canonical frame into the target
    #: category's; ``config_for`` sets it from ``alignment_name`` (conventions).
    alignment: str = "identity"
    #: How the flip is chosen: "similarity" (mean similarity of the keypoints' votes), "object" (mean
    #: similarity of matches of points all over the source) or "prior" (keypoint votes' similarity times
    #: their agreement with the flipped source point in the size-normalised frame).
    flip_score: str = "similarity"
    prior_sigma: float = 0.25  #: width of the "prior" agreement, in bounding-sphere radii
    #: When set, each vote's weight is also multiplied by its agreement with the flipped source point in the
    #: size-normalised frame (a Gaussian of this width in bounding-sphere radii); None: similarity alone.
    #: Within a category the canonical frames and proportions agree, so among votes that look alike the ones
    #: where the canonical space puts them are preferred: along a smooth part (a handle's arc, a blade) the
    #: similarity is nearly flat and the plain average drifts along it (docs/correspondence.md).
    #: ``config_for`` turns it off across categories, whose proportions differ.
    vote_prior_sigma: float | None = 0.07
    object_points: int = 256  #: source surface points whose matches score a flip under "object"
    #: Another flip replaces the identity only if it scores this much higher (ties keep the canonical pose).
    flip_margin: float = 0.02
    #: "mean" (the paper's weighted average) or "robust" (iteratively drop votes far from the estimate).
    aggregation: str = "robust"
    robust_radius: float = 0.15  #: votes farther than this (fraction of target diagonal) are dropped
    similarity_power: float = 1.0  #: votes are weighted by similarity ** power
    offset_correction: bool = True  #: each vote also carries its neighbour's offset to the keypoint
    #: Fine stage after the feature vote: "icp" aligns the source's surface around the keypoint (scaled by the
    #: bounding spheres) to the target's surface around the estimate (open3d ICP) and moves the estimate with
    #: it; "none" keeps the vote.
    refine: str = "icp"
    refine_radius: float = 0.12  #: source surface within this fraction of its diagonal is the patch
    #: ICP is used for a keypoint only if it can undo a known shift of the source patch on the source itself
    #: (``_icp_observable``): a patch that slides along itself (a handle's arc, a blade's flat) would drag the
    #: estimate along it; the share of the shift recovered, in the worst of six directions, must reach this.
    refine_check: float = 0.25
    #: Zoomed re-match after the coarse vote (0: none): the source around its keypoint and the target around the
    #: coarse estimate are rendered again by this many cameras (the coarse directions that see most of the
    #: keypoint's neighbours on the source), each framing a sphere ``zoom_fraction`` of the bounding-sphere
    #: radius, and matched and averaged exactly as the coarse stage; the zoomed average replaces the estimate.
    #: Meant for thin parts (a handle gets a few feature patches of a 224 px view); measured worse than the
    #: coarse vote on teapots (docs/correspondence.md), so off by default.
    zoom_views: int = 0
    zoom_fraction: float = 0.4
    #: The last step: "vote" keeps the estimate above; "anchors" fuses it with where the local affine map of
    #: matched surface anchors around the keypoint carries it (``affordgen_ops.anchor_fit``), each weighted by
    #: its uncertainty, so along a part whose features are the same everywhere (a blade's length) the anchors
    #: decide. None: the category's default (``config_for``, ``ANCHOR_PLACEMENT``), "vote" when none is known.
    placement: str | None = None
    anchor_points: int = 1600  #: source surface points matched as anchors
    anchor_radius: float = 0.35  #: locality of the anchors' fit, in source bounding-sphere radii
    anchor_sigma: float = 0.01  #: the fit's assumed error, fraction of the target's diagonal
    #: An anchor's weight is also (1 - its best similarity, on the source itself, to points farther than this
    #: fraction of the diagonal) ** ``anchor_distinct_power``: the heel and tip count, the blade's flat barely.
    anchor_distinct_radius: float = 0.05
    anchor_distinct_power: float = 2.0
    #: An anchor whose views put it in different places is weighed down by exp(-s^2 / 2 (this x the target's
    #: diagonal)^2), s its matches' spread; None weighs consistent and inconsistent anchors alike.
    anchor_view_spread: float | None = 0.04
    #: The fit is refitted (4 times) with each anchor weighed by a Gaussian of its residual, this fraction of
    #: the target's diagonal wide; None fits once.
    anchor_residual: float | None = 0.025
    #: Each end of each canonical axis (the bounding box's faces) joins the fit of that axis as an anchor this
    #: many times the best anchor's weight; None leaves the ends out.
    anchor_extreme_weight: float | None = 100.0
    seed: int = 0

    def rig(self) -> ViewRig:
        return ViewRig(n_views=self.n_views, elevations_deg=tuple(self.elevations_deg), fov_deg=self.fov_deg)

    def replace(self, **changes: Any) -> CorrespondenceConfig:
        return dataclasses.replace(self, **changes)


@dataclass
class KeypointVotes:
    """The per-view candidates of one keypoint: one row per (view, visible neighbour)."""

    view: np.ndarray  #: (k,) view index
    source_point: np.ndarray  #: (k, 3) neighbour on the (flipped) source, canonical
    source_pixel: np.ndarray  #: (k, 2) where it projects, (u, v)
    target_pixel: np.ndarray  #: (k, 2) best-matching target pixel, (u, v)
    target_point: np.ndarray  #: (k, 3) that pixel unprojected with the target's depth, canonical
    candidate: np.ndarray  #: (k, 3) the vote's position for the keypoint (target point + offset)
    similarity: np.ndarray  #: (k,) cosine similarity of the match
    used: np.ndarray  #: (k,) bool, kept by the aggregation
    source_index: np.ndarray | None = None  #: (k,) which of the voting source points the row is

    def to_json(self) -> dict[str, list]:
        return {k: np.asarray(v).tolist() for k, v in dataclasses.asdict(self).items()}


@dataclass
class TransferredKeypoint:
    name: str
    canonical: np.ndarray  #: (3,) in the target's canonical frame
    voted: np.ndarray  #: (3,) the feature vote alone, before the geometric refinement
    raw: np.ndarray | None  #: (3,) in the target's raw frame, when its raw_to_canonical is known
    confidence: float  #: 0..1, see ``_confidence``
    votes: KeypointVotes
    #: the zoomed re-match's votes (``zoom_views`` > 0), source and target views around the coarse estimate
    zoom_votes: KeypointVotes | None = None


@dataclass
class CorrespondenceResult:
    """Keypoints on the target, the flip chosen, and what produced them."""

    keypoints: dict[str, TransferredKeypoint]
    flip: str
    flip_scores: dict[str, float]
    backend: str
    backend_description: str
    config: CorrespondenceConfig
    timings_s: dict[str, float] = field(default_factory=dict)

    def to_json(self, votes: bool = False) -> dict[str, Any]:
        """The CLI's JSON: ``keypoints``: name -> {raw, canonical, confidence} (plus the votes when asked)."""
        out: dict[str, Any] = {"keypoints": {}}
        for name, kp in self.keypoints.items():
            entry: dict[str, Any] = {
                "raw": None if kp.raw is None else [float(c) for c in kp.raw],
                "canonical": [float(c) for c in kp.canonical],
                "confidence": float(kp.confidence),
            }
            if votes:
                entry["voted"] = [float(c) for c in kp.voted]
                entry["votes"] = kp.votes.to_json()
                if kp.zoom_votes is not None:
                    entry["zoom_votes"] = kp.zoom_votes.to_json()
            out["keypoints"][name] = entry
        out["flip"] = self.flip
        out["flip_scores"] = {k: float(v) for k, v in self.flip_scores.items()}
        out["backend"] = self.backend
        out["backend_description"] = self.backend_description
        config = dataclasses.asdict(self.config)
        out["config"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.items()}
        return out


# --------------------------------------------------------------------------------------------
# Prepared meshes (rendered views + upsampled features)
# --------------------------------------------------------------------------------------------


@dataclass
class PreparedViews:
    """A mesh rendered from the rig, with features on the match grid and the foreground cells' 3D points."""

    mesh: trimesh.Trimesh
    views: list[RenderedView]
    native: FeatureMaps  #: the backend's own grid (what the source cache stores)
    features: np.ndarray  #: (n, g, g, C) L2-normalised, on the match grid
    cell_mask: np.ndarray  #: (n, g, g) bool, the cell's centre pixel hits the mesh
    cell_points: np.ndarray  #: (n, g, g, 3) that hit point
    cell_pixels: np.ndarray  #: (g,) pixel coordinate (u or v) of each cell's centre
    center: np.ndarray
    radius: float
    diagonal: float


def _mesh_key(mesh: trimesh.Trimesh) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return digest.hexdigest()


def _upsample(maps: FeatureMaps, grid: int) -> np.ndarray:
    """Bilinear upsampling of a feature grid to ``grid`` x ``grid``, renormalised (sub-patch argmax)."""
    feats = maps.features
    if feats.shape[1] == grid and feats.shape[2] == grid:
        return feats
    tensor = torch.from_numpy(np.ascontiguousarray(feats)).permute(0, 3, 1, 2)
    up = torch.nn.functional.interpolate(tensor, size=(grid, grid), mode="bilinear", align_corners=False)
    up = torch.nn.functional.normalize(up, dim=1)
    return up.permute(0, 2, 3, 1).contiguous().numpy()


def prepare_views(mesh: trimesh.Trimesh, backend: FeatureBackend, config: CorrespondenceConfig,
                  features: FeatureMaps | None = None) -> PreparedViews:
    """Render ``mesh`` from the configured rig and compute its features on the match grid.

    ``features`` (the backend's own maps of exactly these views, e.g. from the source cache) skips the backend.
    """
    views = render_mesh(mesh, config.rig(), config.image_size)
    native = features if features is not None else backend.extract(views, mesh)
    return _prepared(mesh, views, native, config)


def _prepared(mesh: trimesh.Trimesh, views: list[RenderedView], native: FeatureMaps,
              config: CorrespondenceConfig) -> PreparedViews:
    """Views plus their features on the match grid; centre, radius and diagonal are always the whole mesh's
    (so zoomed views scale offsets exactly as the coarse ones do)."""
    feats = _upsample(native, config.match_grid)
    cell = config.image_size / config.match_grid
    centres = ((np.arange(config.match_grid) + 0.5) * cell).astype(int)
    cell_mask = np.stack([v.mask[np.ix_(centres, centres)] for v in views])
    cell_points = np.stack([v.points[np.ix_(centres, centres)] for v in views])
    lo, hi = mesh.bounds
    return PreparedViews(
        mesh=mesh, views=views, native=native, features=feats, cell_mask=cell_mask, cell_points=cell_points,
        cell_pixels=centres + 0.5, center=(lo + hi) / 2, radius=float(np.linalg.norm(hi - lo) / 2),
        diagonal=float(np.linalg.norm(hi - lo)),
    )


@dataclass
class PreparedSource:
    """The source under each candidate flip: views, features and each keypoint's voting neighbours."""

    keypoints: dict[str, np.ndarray]  #: canonical, unflipped
    flipped: dict[str, PreparedViews]
    neighbours: dict[str, np.ndarray]  #: keypoint -> (m, 3) surface points, unflipped
    object_points: np.ndarray  #: (k, 3) points spread over the whole surface, unflipped
    samples: np.ndarray  #: (N, 3) the even surface sample everything above is drawn from, unflipped
    key: str
    #: keypoint -> whether ICP can place its patch (``_icp_observable``), made on first use
    icp_observable: dict[tuple, bool] = field(default_factory=dict)
    #: zoomed views around each keypoint, made on first use: (keypoint, flip, zoom_views, zoom_fraction) -> views
    zoomed: dict[tuple, PreparedViews | None] = field(default_factory=dict)
    #: the anchors under a flip and how distinctive each is (``_source_anchors``), made on first use
    anchors: dict[tuple, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


_SOURCE_CACHE: dict[tuple, PreparedSource] = {}


def prepare_source(mesh: trimesh.Trimesh, keypoints: Mapping[str, np.ndarray], config: CorrespondenceConfig,
                   backend: FeatureBackend | None = None, disk_cache: bool = False) -> PreparedSource:
    """Render and featurise the source under every flip once; reused for every target.

    Kept in memory per process; with ``disk_cache`` the backend's feature maps are also stored under
    ``features.cache_dir()/correspondence`` (bundled DINOv2 and FPFH only), so that one CLI call or asset run
    per target pays for the target alone.
    """
    backend = backend or backend_for(config)
    kp = {k: np.asarray(v, dtype=float).reshape(3) for k, v in keypoints.items()}
    mesh_key = _mesh_key(mesh)
    key = (mesh_key, tuple(sorted((k, tuple(np.round(v, 9))) for k, v in kp.items())), _config_key(config))
    if key in _SOURCE_CACHE:
        return _SOURCE_CACHE[key]
    cache_file = _source_cache_file(mesh_key, config, backend) if disk_cache else None
    cached = _read_source_cache(cache_file, candidate_flips(config.flips)) if cache_file is not None else None
    samples, _ = trimesh.sample.sample_surface_even(mesh, config.surface_samples, seed=config.seed)
    if len(samples) < config.m_neighbours:
        samples, _ = trimesh.sample.sample_surface(mesh, config.surface_samples, seed=config.seed)
    samples = np.asarray(samples)
    neighbours = {}
    for name, point in kp.items():
        order = np.argsort(np.linalg.norm(samples - point, axis=1))[: config.m_neighbours]
        neighbours[name] = samples[order]
    flipped = {}
    for flip in candidate_flips(config.flips):
        matrix = _candidate(config, flip)
        flipped_mesh = mesh.copy()
        flipped_mesh.apply_transform(matrix)
        flipped[flip] = prepare_views(flipped_mesh, backend, config, None if cached is None else cached[flip])
    if cache_file is not None and cached is None:
        _write_source_cache(cache_file, {f: p.native for f, p in flipped.items()})
    pick = np.random.default_rng(config.seed).choice(len(samples), min(config.object_points, len(samples)),
                                                      replace=False)
    prepared = PreparedSource(keypoints=kp, flipped=flipped, neighbours=neighbours, object_points=samples[pick],
                              samples=samples, key=mesh_key)
    if len(_SOURCE_CACHE) > 8:
        _SOURCE_CACHE.clear()
    _SOURCE_CACHE[key] = prepared
    return prepared


def clear_source_cache() -> None:
    """Forget the sources prepared in this process (the disk cache stays)."""
    _SOURCE_CACHE.clear()


def _source_cache_file(mesh_key: str, config: CorrespondenceConfig, backend: FeatureBackend) -> Path | None:
    if backend.name not in ("dinov2", "fpfh"):  # a user's checkpoint file may change under the same name
        return None
    render_key = tuple(kv for kv in _config_key(config) if kv[0] not in ("m_neighbours", "surface_samples"))
    digest = hashlib.sha256(repr((mesh_key, render_key, backend.describe(), CACHE_VERSION)).encode()).hexdigest()
    return cache_dir() / "correspondence" / f"source_{digest[:24]}.npz"


def _read_source_cache(path: Path, flips: tuple[str, ...]) -> dict[str, FeatureMaps] | None:
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {f: FeatureMaps(data[f"features_{f}"].astype(np.float32), float(data[f"stride_{f}"]))
                    for f in flips}
    except (OSError, KeyError, ValueError):  # a stale or partial file is simply recomputed
        return None


def _write_source_cache(path: Path, maps: dict[str, FeatureMaps]) -> None:
    arrays: dict[str, np.ndarray] = {}
    for flip, fm in maps.items():
        arrays[f"features_{flip}"] = fm.features.astype(np.float16)
        arrays[f"stride_{flip}"] = np.asarray(fm.stride)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    write_bytes_atomic(path, buffer.getvalue())


def _flip(name: str) -> np.ndarray:
    if name in FLIPS:
        return FLIPS[name]
    if name in AXIS_ROTATIONS:
        return AXIS_ROTATIONS[name]
    raise AffordGenError(f"unknown flip {name!r} (choose from {', '.join(FLIPS)} or an axis rotation)")


def candidate_flips(flips: tuple[str, ...] | str) -> tuple[str, ...]:
    """The flip names a config asks for: a named set (``symmetry``, ``rotations``) or explicit names."""
    if isinstance(flips, str):
        try:
            return FLIP_SETS[flips]
        except KeyError:
            raise AffordGenError(f"unknown flip set {flips!r} (choose from {', '.join(FLIP_SETS)})") from None
    for name in flips:
        _flip(name)
    return tuple(flips)


def config_for(source_category: str | None, target_category: str | None,
               base: CorrespondenceConfig | None = None) -> CorrespondenceConfig:
    """The config for a pair of categories: the pair's alignment (``alignment_name``) when a task relates them;
    a pair without one tries every axis rotation and keeps the one whose keypoint matches look most alike."""
    base = config_for_aligned(source_category, target_category, base)
    if not source_category or not target_category or source_category == target_category:
        return base
    alignment = alignment_name(source_category, target_category)
    if alignment is not None:
        return base.replace(alignment=alignment)
    if base.flips == "symmetry":
        return base.replace(flips="rotations", flip_score="similarity")
    return base


def config_for_aligned(source_category: str | None, target_category: str | None,
                       base: CorrespondenceConfig | None = None) -> CorrespondenceConfig:
    """The config for a pair whose source is already in the target category's frame (a ``TaskSource``):
    the pair's placement (``ANCHOR_PLACEMENT``) and, across categories, no canonical-position vote prior,
    which holds only where proportions agree (docs/correspondence.md)."""
    base = base or CorrespondenceConfig()
    if base.placement is None:
        anchored = source_category == target_category and source_category in ANCHOR_PLACEMENT
        base = base.replace(placement="anchors" if anchored else "vote")
    if source_category and target_category and source_category != target_category:
        base = base.replace(vote_prior_sigma=None)
    return base


def code_version(source_category: str | None, target_category: str | None) -> str:
    """The version of the pair's default transfer (its placement's ``PLACEMENT_VERSIONS`` entry)."""
    return PLACEMENT_VERSIONS[config_for_aligned(source_category, target_category).placement or "vote"]


def _candidate(config: CorrespondenceConfig, flip: str) -> np.ndarray:
    """The transform applied to the source for one candidate: the flip after the category alignment."""
    return _flip(flip) @ _flip(config.alignment)


def _config_key(config: CorrespondenceConfig) -> tuple:
    fields = ("backend", "weights", "layer", "image_size", "n_views", "elevations_deg", "fov_deg", "m_neighbours",
              "surface_samples", "match_grid", "flips", "alignment", "object_points", "seed")
    return tuple((f, getattr(config, f)) for f in fields)


def backend_for(config: CorrespondenceConfig) -> FeatureBackend:
    return make_backend(config.backend, layer=config.layer, weights=config.weights, fpfh_grid=config.match_grid)


# --------------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------------


def _seen_features(views: PreparedViews, i: int, points: np.ndarray,
                   config: CorrespondenceConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which of ``points`` view ``i`` sees (their indices), where they project (u, v) and the features there."""
    index = np.flatnonzero(visible(points, views.views[i], config.visibility_tolerance * views.diagonal))
    if len(index) == 0:
        return index, np.zeros((0, 2)), np.zeros((0, views.features.shape[-1]))
    uv, _ = project(points[index], views.views[i].camera)
    cells = np.clip(np.floor(uv / (config.image_size / config.match_grid)).astype(int), 0, config.match_grid - 1)
    return index, uv, views.features[i, cells[:, 1], cells[:, 0]]


def _foreground(views: PreparedViews, i: int) -> tuple[np.ndarray, np.ndarray]:
    """View ``i``'s cells that hit the mesh: flat indices into the match grid, and their features."""
    flat = np.flatnonzero(views.cell_mask[i].ravel())
    return flat, views.features[i].reshape(-1, views.features.shape[-1])[flat]


def _votes(source: PreparedViews, neighbours: np.ndarray, keypoint: np.ndarray, target: PreparedViews,
           config: CorrespondenceConfig) -> KeypointVotes:
    """Every (view, visible neighbour) of one keypoint matched to its best target pixel in the same view."""
    grid = config.match_grid
    scale = target.radius / source.radius
    rows: dict[str, list] = {k: [] for k in ("view", "sp", "spx", "tpx", "tp", "cand", "sim", "idx")}
    for i in range(len(source.views)):
        seen, uv, src_feats = _seen_features(source, i, neighbours, config)
        if len(seen) == 0:
            continue
        pts = neighbours[seen]
        fg, tgt_feats = _foreground(target, i)
        if len(fg) == 0:
            continue
        sims = src_feats @ tgt_feats.T
        best = np.argmax(sims, axis=1)
        flat = fg[best]
        r, c = np.divmod(flat, grid)
        tpts = target.cell_points[i, r, c]
        offset = (keypoint - pts) * scale if config.offset_correction else np.zeros_like(pts)
        rows["view"].append(np.full(len(pts), i))
        rows["idx"].append(seen)
        rows["sp"].append(pts)
        rows["spx"].append(uv)
        rows["tpx"].append(np.stack([target.cell_pixels[c], target.cell_pixels[r]], axis=1))
        rows["tp"].append(tpts)
        rows["cand"].append(tpts + offset)
        rows["sim"].append(sims[np.arange(len(pts)), best])
    if not rows["view"]:
        empty3 = np.zeros((0, 3))
        return KeypointVotes(np.zeros(0, int), empty3, np.zeros((0, 2)), np.zeros((0, 2)), empty3, empty3,
                             np.zeros(0), np.zeros(0, bool), np.zeros(0, int))
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    return KeypointVotes(view=cat["view"], source_point=cat["sp"], source_pixel=cat["spx"], target_pixel=cat["tpx"],
                         target_point=cat["tp"], candidate=cat["cand"], similarity=cat["sim"],
                         used=np.ones(len(cat["sim"]), bool), source_index=cat["idx"])


def _zoom_directions(flipped: PreparedViews, neighbours: np.ndarray, config: CorrespondenceConfig) -> np.ndarray:
    """The coarse rig's directions that see most of the keypoint's neighbours on the source (best first).

    Chosen on the source alone, so every target of a source is zoomed from the same directions.
    """
    counts = np.array([visible(neighbours, view, config.visibility_tolerance * flipped.diagonal).sum()
                       for view in flipped.views])
    order = [int(i) for i in np.argsort(-counts, kind="stable") if counts[i] > 0][: config.zoom_views]
    return rig_directions(config.rig())[order]


def _zoomed_source(source: PreparedSource, name: str, flip: str, matrix: np.ndarray, config: CorrespondenceConfig,
                   backend: FeatureBackend) -> tuple[np.ndarray, PreparedViews] | None:
    """Zoom directions and the source's zoomed views around keypoint ``name`` under ``flip`` (made once)."""
    key = (name, flip, config.zoom_views, config.zoom_fraction)
    if key not in source.zoomed:
        flipped = source.flipped[flip]
        neighbours = transform_points(matrix, source.neighbours[name])
        directions = _zoom_directions(flipped, neighbours, config)
        if len(directions) == 0:
            source.zoomed[key] = None
        else:
            centre = transform_points(matrix, source.keypoints[name][None])[0]
            cameras = cameras_toward(directions, centre, config.zoom_fraction * flipped.radius, config.image_size,
                                     config.fov_deg)
            views = render_views(flipped.mesh, cameras)
            source.zoomed[key] = (directions, _prepared(flipped.mesh, views, backend.extract(views, flipped.mesh),
                                                        config))
    return source.zoomed[key]


def _zoom(source: PreparedSource, best: str, matrix: np.ndarray, coarse: Mapping[str, np.ndarray],
          target_mesh: trimesh.Trimesh, target: PreparedViews, config: CorrespondenceConfig,
          backend: FeatureBackend) -> dict[str, tuple[np.ndarray, KeypointVotes]]:
    """Re-match every keypoint in views zoomed on the source keypoint and on its coarse estimate on the target.

    All keypoints' target views go through the backend in one batch. A keypoint whose zoomed match finds no
    visible neighbour keeps its coarse estimate (it is left out of the answer).
    """
    flipped = source.flipped[best]
    scale = target.radius / flipped.radius
    plans, cameras = [], []
    for name, estimate in coarse.items():
        zoomed = _zoomed_source(source, name, best, matrix, config, backend)
        if zoomed is None:
            continue
        directions, zsource = zoomed
        cams = cameras_toward(directions, estimate, config.zoom_fraction * flipped.radius * scale,
                              config.image_size, config.fov_deg)
        plans.append((name, zsource, len(cameras), len(cams)))
        cameras.extend(cams)
    if not cameras:
        return {}
    views = render_views(target_mesh, cameras)
    native = backend.extract(views, target_mesh)
    out: dict[str, tuple[np.ndarray, KeypointVotes]] = {}
    for name, zsource, start, count in plans:
        part = FeatureMaps(native.features[start:start + count], native.stride)
        ztarget = _prepared(target_mesh, views[start:start + count], part, config)
        votes = _votes(zsource, transform_points(matrix, source.neighbours[name]),
                       transform_points(matrix, source.keypoints[name][None])[0], ztarget, config)
        if len(votes.similarity):
            out[name] = (_aggregate(votes, target.diagonal, config), votes)
    return out


def _prior(votes: KeypointVotes, source: PreparedViews, target: PreparedViews, sigma: float) -> np.ndarray:
    """Agreement (0..1) of each vote with its source point, both centred and scaled by their bounding spheres."""
    src_norm = (votes.source_point - source.center) / source.radius
    tgt_norm = (votes.target_point - target.center) / target.radius
    return np.exp(-((src_norm - tgt_norm) ** 2).sum(1) / (2 * sigma**2))


def _aggregate(votes: KeypointVotes, diagonal: float, config: CorrespondenceConfig,
               prior: np.ndarray | None = None) -> np.ndarray:
    """Weighted average of the candidates (the paper's), optionally re-centred on its inliers."""
    weights = np.clip(votes.similarity, 1e-6, None) ** config.similarity_power
    if prior is not None:
        weights = weights * np.clip(prior, 1e-6, None)
    estimate = (weights[:, None] * votes.candidate).sum(0) / weights.sum()
    if config.aggregation == "mean":
        return estimate
    if config.aggregation != "robust":
        raise AffordGenError(f"unknown aggregation {config.aggregation!r} (mean or robust)")
    # start from the weighted medoid: the vote with most weight near it, so one outlier cluster can't pull it
    dist = np.linalg.norm(votes.candidate[:, None] - votes.candidate[None], axis=2)
    radius = config.robust_radius * diagonal
    support = (weights[None] * (dist < radius)).sum(1)
    estimate = votes.candidate[int(np.argmax(support))]
    for _ in range(5):
        used = np.linalg.norm(votes.candidate - estimate, axis=1) < radius
        if not used.any():
            break
        new = (weights[used, None] * votes.candidate[used]).sum(0) / weights[used].sum()
        if np.allclose(new, estimate):
            break
        estimate = new
    votes.used = np.linalg.norm(votes.candidate - estimate, axis=1) < radius
    return estimate


def _refine_icp(source_points: np.ndarray, keypoint: np.ndarray, estimate: np.ndarray, target_points: np.ndarray,
                scale: float, source_diagonal: float, config: CorrespondenceConfig) -> np.ndarray:
    """Move ``estimate`` with the rigid ICP fit of the source patch around ``keypoint`` onto the target surface.

    The patch is first scaled by the ratio of bounding spheres and placed so that the keypoint sits on the
    estimate; a fit that moves the estimate further than the patch radius is not trusted.
    """
    import open3d as o3d

    radius = config.refine_radius * source_diagonal
    patch = source_points[np.linalg.norm(source_points - keypoint, axis=1) < radius]
    if len(patch) < 20:
        return estimate
    placed = estimate + (patch - keypoint) * scale
    t_radius = radius * scale
    near = target_points[np.linalg.norm(target_points - estimate, axis=1) < 2.0 * t_radius]
    if len(near) < 20:
        return estimate
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(placed))
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(near))
    fit = o3d.pipelines.registration.registration_icp(
        src, tgt, 0.5 * t_radius, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
    refined = transform_points(np.asarray(fit.transformation), estimate[None])[0]
    if fit.fitness < 0.3 or np.linalg.norm(refined - estimate) > t_radius:
        return estimate
    return refined


def _icp_observable(source: PreparedSource, name: str, config: CorrespondenceConfig) -> bool:
    """Whether the ICP stage can locate keypoint ``name``: shift its patch on the source by a few known offsets
    (3 % of the diagonal, fixed directions from the seed) and fit it back onto the source itself.

    A patch whose surface is the same along some direction (a tube, a flat) does not come back along it, and
    on a target ICP would slide the estimate along that direction by whatever the fit prefers; such a
    keypoint keeps its feature vote. Decided on the source alone, once, so every target is treated alike.
    """
    key = (name, config.refine_radius, config.refine_check, config.seed)
    if key not in source.icp_observable:
        lo, hi = source.samples.min(0), source.samples.max(0)
        diagonal = float(np.linalg.norm(hi - lo))
        keypoint = source.keypoints[name]
        directions = np.random.default_rng(config.seed).normal(size=(6, 3))
        shifts = 0.03 * diagonal * directions / np.linalg.norm(directions, axis=1, keepdims=True)
        recovered = []
        for shift in shifts:
            back = _refine_icp(source.samples, keypoint, keypoint + shift, source.samples, 1.0, diagonal, config)
            recovered.append(1.0 - np.linalg.norm(back - keypoint) / np.linalg.norm(shift))
        source.icp_observable[key] = bool(np.min(recovered) >= config.refine_check)
    return source.icp_observable[key]


def _distinctiveness(flipped: PreparedViews, points: np.ndarray, config: CorrespondenceConfig) -> np.ndarray:
    """Per point, averaged over the views that see it: 1 - its best feature similarity to the source's own
    pixels farther than ``anchor_distinct_radius`` of the diagonal from it (0 for a point no view sees)."""
    total, seen_in = np.zeros(len(points)), np.zeros(len(points))
    for i in range(len(flipped.views)):
        index, _, own = _seen_features(flipped, i, points, config)
        foreground, others = _foreground(flipped, i)
        if len(index) == 0 or len(foreground) == 0:
            continue
        where = flipped.cell_points[i].reshape(-1, 3)[foreground]
        far = cdist(points[index], where) > config.anchor_distinct_radius * flipped.diagonal
        best_far = np.where(far, own @ others.T, -1.0).max(1)
        total[index] += 1.0 - best_far
        seen_in[index] += 1
    return np.where(seen_in > 0, total / np.maximum(seen_in, 1), 0.0)


def _source_anchors(source: PreparedSource, flip: str, matrix: np.ndarray,
                    config: CorrespondenceConfig) -> tuple[np.ndarray, np.ndarray]:
    """The anchors (a seeded subset of the source's even surface sample) under ``flip`` and their weights from
    the source alone (distinctiveness ** power); made once per source, flip and setting."""
    key = (flip, config.anchor_points, config.anchor_distinct_radius, config.anchor_distinct_power, config.seed)
    if key not in source.anchors:
        rng = np.random.default_rng(config.seed)
        count = min(config.anchor_points, len(source.samples))
        points = transform_points(matrix, source.samples[rng.choice(len(source.samples), count, replace=False)])
        distinct = _distinctiveness(source.flipped[flip], points, config)
        source.anchors[key] = (points, np.clip(distinct, 0.0, None) ** config.anchor_distinct_power)
    return source.anchors[key]


def _anchor_matches(source: PreparedSource, flip: str, matrix: np.ndarray, target: PreparedViews,
                    config: CorrespondenceConfig) -> AnchorMatches:
    """The source's anchors matched onto the target under ``flip``, weighted by how distinctive they are."""
    points, weights = _source_anchors(source, flip, matrix, config)
    votes = _votes(source.flipped[flip], points, points.mean(0), target, config)
    spread = None if config.anchor_view_spread is None else config.anchor_view_spread * target.diagonal
    return match_anchors(points, votes.source_index, votes.target_point, votes.similarity, weights,
                         view_spread=spread)


def _box_ends(anchors: AnchorMatches, source: PreparedViews, target: PreparedViews,
              config: CorrespondenceConfig) -> Extremes | None:
    """The bounding boxes' ends the fit uses on this target (``anchor_extreme_weight``), made once per target."""
    if config.anchor_extreme_weight is None:
        return None
    return bounding_extremes(source.mesh.vertices, target.mesh.bounds,
                             config.anchor_extreme_weight * float(anchors.weight.max(initial=0.0)),
                             EXTREME_TOLERANCE * source.diagonal)


def _anchored(anchors: AnchorMatches, extremes: Extremes | None, votes: KeypointVotes, estimate: np.ndarray,
              keypoint: np.ndarray, source: PreparedViews, target: PreparedViews,
              config: CorrespondenceConfig) -> np.ndarray:
    """``estimate`` fused with the anchors' local affine fit at ``keypoint`` (flipped source frame)."""
    residual = None if config.anchor_residual is None else config.anchor_residual * target.diagonal
    try:
        fit = local_affine(anchors, keypoint, config.anchor_radius * source.radius, target.radius / source.radius,
                           residual=residual, extremes=extremes)
    except ValueError:  # no anchor near the keypoint matched in two views: the vote is all there is
        return estimate
    used = votes.used if votes.used.any() else np.ones(len(votes.similarity), bool)
    spread = vote_covariance(votes.candidate[used], votes.similarity[used])
    return fuse(estimate, spread, fit, config.anchor_sigma * target.diagonal, VOTE_FLOOR * target.diagonal)


def _confidence(votes: KeypointVotes, estimate: np.ndarray, diagonal: float) -> float:
    """Mean similarity of the votes times the share of vote weight within 5% of the diagonal of the answer.

    High only when the matches look alike *and* agree in 3D; votes scattered over the target give a low one.
    """
    if len(votes.similarity) == 0:
        return 0.0
    weights = np.clip(votes.similarity, 0.0, None)
    if weights.sum() <= 0:
        return 0.0
    near = np.linalg.norm(votes.candidate - estimate, axis=1) < 0.05 * diagonal
    agreement = float(weights[near].sum() / weights.sum())
    return float(np.clip(weights.mean(), 0.0, 1.0) * agreement)


def _flip_score(votes: dict[str, KeypointVotes], source: PreparedViews, target: PreparedViews,
                object_votes: KeypointVotes | None, config: CorrespondenceConfig) -> float:
    """How well the source under a flip matches the target (higher is better)."""
    if config.flip_score == "object":
        if object_votes is None or len(object_votes.similarity) == 0:
            return float("-inf")
        return float(object_votes.similarity.mean())
    sims, agree = [], []
    for v in votes.values():
        if len(v.similarity) == 0:
            continue
        sims.append(v.similarity)
        agree.append(v.similarity * _prior(v, source, target, config.prior_sigma))
    if not sims:
        return float("-inf")
    if config.flip_score == "similarity":
        return float(np.concatenate(sims).mean())
    if config.flip_score == "prior":
        return float(np.concatenate(agree).mean())
    raise AffordGenError(f"unknown flip_score {config.flip_score!r} (similarity, object or prior)")


# --------------------------------------------------------------------------------------------
# The transfer
# --------------------------------------------------------------------------------------------


def transfer_keypoints(
    source_mesh: trimesh.Trimesh,
    source_keypoints: Mapping[str, np.ndarray],
    target_mesh: trimesh.Trimesh,
    config: CorrespondenceConfig | None = None,
    target_raw_to_canonical: np.ndarray | None = None,
    source: PreparedSource | None = None,
    backend: FeatureBackend | None = None,
    disk_cache: bool = True,
) -> CorrespondenceResult:
    """Carry ``source_keypoints`` (source canonical frame) onto ``target_mesh`` (its canonical frame).

    ``target_raw_to_canonical`` (4x4), when given, also maps each keypoint back into the target's raw frame.
    ``source`` reuses a ``prepare_source`` result (the benchmark and a library run share one per source);
    ``backend`` overrides the one ``config`` names (the benchmark's sweeps share one model across layers).
    """
    config = config or CorrespondenceConfig()
    if not source_keypoints:
        raise AffordGenError("no source keypoints to transfer")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    backend = backend or backend_for(config)
    if source is None:
        source = prepare_source(source_mesh, source_keypoints, config, backend, disk_cache=disk_cache)
    timings["source_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    target = prepare_views(target_mesh, backend, config)
    timings["target_features_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    per_flip: dict[str, dict[str, KeypointVotes]] = {}
    scores: dict[str, float] = {}
    for flip in candidate_flips(config.flips):
        matrix = _candidate(config, flip)
        flipped = source.flipped[flip]
        per_flip[flip] = {
            name: _votes(flipped, transform_points(matrix, source.neighbours[name]),
                         transform_points(matrix, point[None])[0], target, config)
            for name, point in source.keypoints.items()
        }
        object_votes = None
        if config.flip_score == "object":
            spread = transform_points(matrix, source.object_points)
            object_votes = _votes(flipped, spread, spread.mean(0), target, config)
        scores[flip] = _flip_score(per_flip[flip], flipped, target, object_votes, config)
    best = max(scores, key=lambda k: scores[k])
    if "identity" in scores and scores[best] - scores["identity"] < config.flip_margin:
        best = "identity"
    raw_from_canonical = None if target_raw_to_canonical is None else np.linalg.inv(target_raw_to_canonical)
    if config.refine not in ("none", "icp"):
        raise AffordGenError(f"unknown refine {config.refine!r} (none or icp)")
    placement = config.placement or "vote"
    if placement not in ("vote", "anchors"):
        raise AffordGenError(f"unknown placement {placement!r} (vote or anchors)")
    target_samples = None
    best_matrix = _candidate(config, best)
    if config.refine == "icp":
        target_samples, _ = trimesh.sample.sample_surface_even(target_mesh, config.surface_samples, seed=config.seed)
        best_samples = transform_points(best_matrix, source.samples)
    coarse: dict[str, np.ndarray] = {}
    for name, votes in per_flip[best].items():
        if len(votes.similarity) == 0:
            raise AffordGenError(f"keypoint {name!r}: no source neighbour is visible in any view")
        prior = None
        if config.vote_prior_sigma is not None:
            prior = _prior(votes, source.flipped[best], target, config.vote_prior_sigma)
        coarse[name] = _aggregate(votes, target.diagonal, config, prior)
    zoomed = _zoom(source, best, best_matrix, coarse, target_mesh, target, config, backend) if config.zoom_views else {}
    anchors = extremes = None
    if placement == "anchors":
        anchors = _anchor_matches(source, best, best_matrix, target, config)
        extremes = _box_ends(anchors, source.flipped[best], target, config)
    keypoints: dict[str, TransferredKeypoint] = {}
    for name, votes in per_flip[best].items():
        confidence = _confidence(votes, coarse[name], target.diagonal)
        voted, zoom_votes = zoomed.get(name, (coarse[name], None))
        estimate = voted
        flipped_view = source.flipped[best]
        keypoint = transform_points(best_matrix, source.keypoints[name][None])[0]
        if target_samples is not None and _icp_observable(source, name, config):
            estimate = _refine_icp(best_samples, keypoint, voted, np.asarray(target_samples),
                                   target.radius / flipped_view.radius, flipped_view.diagonal, config)
        if anchors is not None:
            estimate = _anchored(anchors, extremes, votes, estimate, keypoint, flipped_view, target, config)
        raw = None if raw_from_canonical is None else transform_points(raw_from_canonical, estimate[None])[0]
        keypoints[name] = TransferredKeypoint(name=name, canonical=estimate, voted=voted, raw=raw,
                                              confidence=confidence, votes=votes, zoom_votes=zoom_votes)
    timings["match_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    return CorrespondenceResult(keypoints=keypoints, flip=best, flip_scores=scores, backend=backend.name,
                                backend_description=backend.describe(), config=config, timings_s=timings)


class CanonicalMeshLike(Protocol):
    """What ``transfer_canonical`` reads (``affordgen_ops.canonical_store.CanonicalMesh`` fits)."""

    category: str
    keypoints: dict[str, np.ndarray]
    raw_to_canonical: np.ndarray

    def load_mesh(self) -> trimesh.Trimesh: ...


def transfer_canonical(source: CanonicalMeshLike, target: CanonicalMeshLike,
                       names: Mapping[str, str] | Sequence[str] | None = None,
                       config: CorrespondenceConfig | None = None, **kwargs: Any) -> CorrespondenceResult:
    """Transfer between two canonical meshes as the pipeline stores them.

    ``names`` maps source keypoint names to the names they get on the target (a cross-category task's
    ``handle_grip -> handle_grip, spout_tip -> pour_lip``); a list keeps the names; ``None`` takes all the
    source's keypoints. The config comes from ``config_for`` (the categories' alignment) unless given.
    """
    if names is None:
        mapping = {k: k for k in source.keypoints}
    elif isinstance(names, Mapping):
        mapping = dict(names)
    else:
        mapping = {k: k for k in names}
    missing = [k for k in mapping if k not in source.keypoints]
    if missing:
        raise AffordGenError(f"source {source.category} mesh has no keypoint(s) {', '.join(missing)}")
    config = config or config_for(source.category, target.category)
    result = transfer_keypoints(source.load_mesh(), {k: source.keypoints[k] for k in mapping}, target.load_mesh(),
                                config, target_raw_to_canonical=np.asarray(target.raw_to_canonical, dtype=float),
                                **kwargs)
    result.keypoints = {mapping[k]: dataclasses.replace(v, name=mapping[k]) for k, v in result.keypoints.items()}
    return result


def copy_baseline(source_mesh: trimesh.Trimesh, source_keypoints: Mapping[str, np.ndarray],
                  target_mesh: trimesh.Trimesh, per_axis: bool = False) -> dict[str, np.ndarray]:
    """The baseline correspondence must beat: the source keypoint's position copied in the normalised frame.

    Normalised means centred on the bounding box and divided by its diagonal (``per_axis``: by each extent).
    """
    s_lo, s_hi = source_mesh.bounds
    t_lo, t_hi = target_mesh.bounds
    s_c, t_c = (s_lo + s_hi) / 2, (t_lo + t_hi) / 2
    if per_axis:
        scale = (t_hi - t_lo) / np.maximum(s_hi - s_lo, 1e-12)
    else:
        scale = np.full(3, np.linalg.norm(t_hi - t_lo) / np.linalg.norm(s_hi - s_lo))
    return {k: t_c + (np.asarray(v, dtype=float) - s_c) * scale for k, v in source_keypoints.items()}


def correspondence_png(source_mesh: trimesh.Trimesh, source_keypoints: Mapping[str, np.ndarray],
                       target_mesh: trimesh.Trimesh, target_keypoints: Mapping[str, np.ndarray],
                       title: str = "") -> bytes:
    """PNG of the source (top row) and the target (bottom row) in their canonical frames, keypoints marked."""
    from PIL import Image

    from affordgen_ops.previews import render_views_png

    top = Image.open(io.BytesIO(render_views_png(source_mesh, dict(source_keypoints), title=f"source {title}".strip())))
    bottom = Image.open(io.BytesIO(render_views_png(target_mesh, dict(target_keypoints),
                                                    title=f"target {title}".strip())))
    width = max(top.width, bottom.width)
    canvas = Image.new("RGB", (width, top.height + bottom.height), "white")
    canvas.paste(top.convert("RGB"), (0, 0))
    canvas.paste(bottom.convert("RGB"), (0, top.height))
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()
