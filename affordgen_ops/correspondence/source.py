"""The source prepared once for every target: its views and features under each flip, each keypoint's voting
neighbours, kept in memory per process and, for the bundled backends, on disk.

A CLI call or an asset run per target then pays for the target alone.
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from affordgen_ops.correspondence.config import CorrespondenceConfig, backend_for
from affordgen_ops.correspondence.features import FeatureBackend, FeatureMaps, cache_dir
from affordgen_ops.correspondence.flips import candidate_flips, candidate_transform
from affordgen_ops.correspondence.views import PreparedViews, prepare_views, views_with_features
from affordgen_ops.storage import write_bytes_atomic

#: Bumped when what the source feature cache stores changes meaning.
CACHE_VERSION = 1


@dataclass
class PreparedSource:
    """The source under each candidate flip: views, features and each keypoint's voting neighbours."""

    keypoints: dict[str, np.ndarray]  #: canonical, unflipped
    flipped: dict[str, PreparedViews]
    neighbours: dict[str, np.ndarray]  #: keypoint -> (m, 3) surface points, unflipped
    object_points: np.ndarray  #: (k, 3) points spread over the whole surface, unflipped
    samples: np.ndarray  #: (N, 3) the even surface sample everything above is drawn from, unflipped
    key: str
    #: keypoint -> whether ICP can place its patch (``icp_can_place``), made on first use
    icp_observable: dict[tuple, bool] = field(default_factory=dict)
    #: zoomed views around each keypoint, made on first use: (keypoint, flip, zoom_views, zoom_fraction) -> views
    zoomed: dict[tuple, PreparedViews | None] = field(default_factory=dict)
    #: the anchors under a flip and how distinctive each is (``_source_anchors``), made on first use
    anchors: dict[tuple, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


_SOURCE_CACHE: dict[tuple, PreparedSource] = {}


def _mesh_key(mesh: trimesh.Trimesh) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return digest.hexdigest()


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
        matrix = candidate_transform(config, flip)
        flipped_mesh = mesh.copy()
        flipped_mesh.apply_transform(matrix)
        flipped[flip] = prepare_views(flipped_mesh, backend, config, None if cached is None else cached[flip])
    if cache_file is not None and cached is None:
        _write_source_cache(cache_file, {f: p.native for f, p in flipped.items()})
        # match with the features as the cache keeps them (float16): the run that fills the cache then gives,
        # bit for bit, what every later run reading it gives (the same input, the same points)
        flipped = {f: views_with_features(p.mesh, p.views, _as_stored(p.native), config) for f, p in flipped.items()}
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


def _as_stored(maps: FeatureMaps) -> FeatureMaps:
    """``maps`` as ``_read_source_cache`` reads them back from ``_write_source_cache``'s float16."""
    return FeatureMaps(maps.features.astype(np.float16).astype(np.float32), maps.stride)


def _write_source_cache(path: Path, maps: dict[str, FeatureMaps]) -> None:
    arrays: dict[str, np.ndarray] = {}
    for flip, fm in maps.items():
        arrays[f"features_{flip}"] = fm.features.astype(np.float16)
        arrays[f"stride_{flip}"] = np.asarray(fm.stride)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    write_bytes_atomic(path, buffer.getvalue())


def _config_key(config: CorrespondenceConfig) -> tuple:
    fields = ("backend", "weights", "layer", "image_size", "n_views", "elevations_deg", "fov_deg", "m_neighbours",
              "surface_samples", "match_grid", "flips", "alignment", "object_points", "seed")
    return tuple((f, getattr(config, f)) for f in fields)
