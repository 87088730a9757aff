"""Pictures a person looks at: a mesh from three orthographic views with its keypoints marked.

Rendered with matplotlib's Agg backend (no display, no GPU), so previews work in Dagster metadata,
the CLI and CI alike.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import trimesh
from matplotlib.collections import PolyCollection

#: (title, horizontal axis, vertical axis, viewing axis, sign of the viewing direction)
_VIEWS = (("front (-y)", 0, 2, 1, 1.0), ("side (+x)", 1, 2, 0, -1.0), ("top (+z)", 0, 1, 2, -1.0))
_KEYPOINT_COLOURS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4")
_MAX_FACES = 6000


def _shaded_faces(mesh: trimesh.Trimesh, view_axis: int, sign: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles sorted back to front along the viewing axis, with Lambert shades."""
    if len(mesh.faces) > _MAX_FACES:
        mesh = mesh.simplify_quadric_decimation(face_count=_MAX_FACES) if _has_decimation() else mesh
    tris = mesh.triangles
    normals = mesh.face_normals
    depth = tris[:, :, view_axis].mean(axis=1) * sign
    order = np.argsort(depth)[::-1]
    light = np.array([0.3, -0.5, 0.8])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.abs(normals @ light)
    return tris[order], shade[order], order


def _has_decimation() -> bool:
    try:
        import fast_simplification  # noqa: F401
    except ImportError:
        return False
    return True


def render_views_png(
    mesh: trimesh.Trimesh,
    keypoints: dict[str, np.ndarray] | None = None,
    title: str = "",
    size_px: int = 900,
) -> bytes:
    """PNG bytes of ``mesh`` seen from the front, the side and the top, keypoints as labelled dots."""
    fig, axes = plt.subplots(1, 3, figsize=(size_px / 100, size_px / 300), dpi=100)
    bounds = mesh.bounds
    pad = 0.05 * float(np.linalg.norm(bounds[1] - bounds[0]))
    for ax, (name, h, v, view_axis, sign) in zip(axes, _VIEWS, strict=True):
        tris, shade, _ = _shaded_faces(mesh, view_axis, sign)
        colours = np.clip(np.outer(shade, [0.62, 0.70, 0.80]), 0, 1)
        ax.add_collection(PolyCollection(tris[:, :, [h, v]], facecolors=colours, edgecolors="none"))
        for i, (label, point) in enumerate((keypoints or {}).items()):
            colour = _KEYPOINT_COLOURS[i % len(_KEYPOINT_COLOURS)]
            ax.scatter(point[h], point[v], s=40, c=colour, edgecolors="black", linewidths=0.6, zorder=5)
            ax.annotate(label, (point[h], point[v]), fontsize=6, color=colour, xytext=(3, 3),
                        textcoords="offset points", zorder=6)
        ax.set_xlim(bounds[0][h] - pad, bounds[1][h] + pad)
        ax.set_ylim(bounds[0][v] - pad, bounds[1][v] + pad)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=7)
        ax.tick_params(labelsize=5)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    return buffer.getvalue()
