"""A mesh rendered from the rig with its features on the match grid: what source and target are matched on.

Centre, radius and diagonal are always the whole mesh's, so zoomed views scale offsets as the coarse ones do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from affordgen_ops.correspondence.config import CorrespondenceConfig
from affordgen_ops.correspondence.features import FeatureBackend, FeatureMaps
from affordgen_ops.correspondence.rendering import RenderedView, render_mesh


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


def _upsample(maps: FeatureMaps, grid: int) -> np.ndarray:
    """Bilinear upsampling of a feature grid to ``grid`` x ``grid``, renormalised (sub-patch argmax)."""
    import torch  # here, not at the top: the Definitions import this module and need no torch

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
    return views_with_features(mesh, views, native, config)


def views_with_features(mesh: trimesh.Trimesh, views: list[RenderedView], native: FeatureMaps,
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
