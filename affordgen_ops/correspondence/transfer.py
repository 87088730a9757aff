"""The transfer itself: ``transfer_keypoints`` runs the stages in order (vote under every flip, keep the best
flip, then zoom, ICP and anchors as configured); ``transfer_canonical`` does it for stored canonical meshes.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
import trimesh

from affordgen_ops.correspondence.anchors import box_ends, fuse_with_anchors, match_source_anchors
from affordgen_ops.correspondence.config import CorrespondenceConfig, backend_for, config_for
from affordgen_ops.correspondence.edges import EDGE_KEYPOINTS, refine_edge
from affordgen_ops.correspondence.features import FeatureBackend
from affordgen_ops.correspondence.flips import candidate_flips, candidate_transform
from affordgen_ops.correspondence.holes import HOLE_KEYPOINTS, refine_hole
from affordgen_ops.correspondence.icp import icp_can_place, refine_icp
from affordgen_ops.correspondence.results import CorrespondenceResult, KeypointVotes, TransferredKeypoint
from affordgen_ops.correspondence.source import PreparedSource, prepare_source
from affordgen_ops.correspondence.views import prepare_views
from affordgen_ops.correspondence.voting import aggregate_votes, match_votes, score_flip, vote_confidence, vote_prior
from affordgen_ops.correspondence.zoom import zoom_rematch
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sidecar import transform_points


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
        matrix = candidate_transform(config, flip)
        flipped = source.flipped[flip]
        per_flip[flip] = {
            name: match_votes(flipped, transform_points(matrix, source.neighbours[name]),
                              transform_points(matrix, point[None])[0], target, config)
            for name, point in source.keypoints.items()
        }
        object_votes = None
        if config.flip_score == "object":
            spread = transform_points(matrix, source.object_points)
            object_votes = match_votes(flipped, spread, spread.mean(0), target, config)
        scores[flip] = score_flip(per_flip[flip], flipped, target, object_votes, config)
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
    best_matrix = candidate_transform(config, best)
    if config.refine == "icp":
        target_samples, _ = trimesh.sample.sample_surface_even(target_mesh, config.surface_samples, seed=config.seed)
        best_samples = transform_points(best_matrix, source.samples)
    coarse: dict[str, np.ndarray] = {}
    for name, votes in per_flip[best].items():
        if len(votes.similarity) == 0:
            raise AffordGenError(f"keypoint {name!r}: no source neighbour is visible in any view")
        prior = None
        if config.vote_prior_sigma is not None:
            prior = vote_prior(votes, source.flipped[best], target, config.vote_prior_sigma)
        coarse[name] = aggregate_votes(votes, target.diagonal, config, prior)
    zoomed: dict[str, tuple[np.ndarray, KeypointVotes]] = {}
    if config.zoom_views:
        zoomed = zoom_rematch(source, best, best_matrix, coarse, target_mesh, target, config, backend)
    anchors = extremes = None
    if placement == "anchors":
        anchors = match_source_anchors(source, best, best_matrix, target, config)
        extremes = box_ends(anchors, source.flipped[best], target, config)
    keypoints: dict[str, TransferredKeypoint] = {}
    for name, votes in per_flip[best].items():
        confidence = vote_confidence(votes, coarse[name], target.diagonal)
        voted, zoom_votes = zoomed.get(name, (coarse[name], None))
        estimate = voted
        flipped_view = source.flipped[best]
        keypoint = transform_points(best_matrix, source.keypoints[name][None])[0]
        if target_samples is not None and icp_can_place(source, name, config):
            estimate = refine_icp(best_samples, keypoint, voted, np.asarray(target_samples),
                                  target.radius / flipped_view.radius, flipped_view.diagonal, config)
        if anchors is not None:
            estimate = fuse_with_anchors(anchors, extremes, votes, estimate, keypoint, flipped_view, target, config)
        if config.refine_holes and name in HOLE_KEYPOINTS:
            estimate, _ = refine_hole(target_mesh, estimate, HOLE_KEYPOINTS[name])
        if config.refine_edges and name in EDGE_KEYPOINTS:
            estimate, _ = refine_edge(target_mesh, estimate, EDGE_KEYPOINTS[name])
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
