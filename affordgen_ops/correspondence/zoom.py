"""The optional zoomed re-match (``zoom_views``): source and target rendered again close around the keypoint and
its coarse estimate, and voted on exactly as the coarse stage, for thin parts a 224 px view barely resolves.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import trimesh

from affordgen_ops.correspondence.config import CorrespondenceConfig
from affordgen_ops.correspondence.features import FeatureBackend, FeatureMaps
from affordgen_ops.correspondence.rendering import cameras_toward, render_views, rig_directions, visible
from affordgen_ops.correspondence.results import KeypointVotes
from affordgen_ops.correspondence.source import PreparedSource
from affordgen_ops.correspondence.views import PreparedViews, views_with_features
from affordgen_ops.correspondence.voting import aggregate_votes, match_votes
from affordgen_ops.sidecar import transform_points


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
            features = backend.extract(views, flipped.mesh)
            source.zoomed[key] = (directions, views_with_features(flipped.mesh, views, features, config))
    return source.zoomed[key]


def zoom_rematch(source: PreparedSource, best: str, matrix: np.ndarray, coarse: Mapping[str, np.ndarray],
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
        ztarget = views_with_features(target_mesh, views[start:start + count], part, config)
        votes = match_votes(zsource, transform_points(matrix, source.neighbours[name]),
                            transform_points(matrix, source.keypoints[name][None])[0], ztarget, config)
        if len(votes.similarity):
            out[name] = (aggregate_votes(votes, target.diagonal, config), votes)
    return out
