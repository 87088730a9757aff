"""The cutting edge of a knife or saw, found on its canonical mesh (no keypoint).

A blade lying flat in its canonical frame (``conventions.CANONICAL_DIRECTION``: long axis x, blade toward
+x, edge toward -y) is the thin part of the tool: slice the surface along x, call a slice blade where its
thickness in z is at most ``thin_fraction`` of the thickest slice (the handle), and take in every blade slice
the surface point furthest toward -y. Those points are the edge the physical cut check puts on the food;
the blade's tip and heel slices are dropped, where the edge curves away.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

SLICES = 48
SAMPLES = 20000


def blade_edge(mesh, thin_fraction: float = 0.5, trim_fraction: float = 0.1, slices: int = SLICES) -> np.ndarray:
    """(M, 3) canonical points along the cutting edge of a flat-lying blade mesh (``trimesh.Trimesh``)."""
    points = np.asarray(mesh.sample(SAMPLES, seed=0))
    lo, hi = points[:, 0].min(), points[:, 0].max()
    edges = np.linspace(lo, hi, slices + 1)
    which = np.clip(np.digitize(points[:, 0], edges) - 1, 0, slices - 1)
    thickness = np.array([np.ptp(points[which == k, 2]) if np.any(which == k) else 0.0 for k in range(slices)])
    thin = thickness <= thin_fraction * thickness.max()
    # the blade: the longest run of thin slices on the +x side of the tool's middle
    runs, start = [], None
    for k in range(slices + 1):
        if k < slices and thin[k]:
            start = k if start is None else start
        elif start is not None:
            runs.append((start, k))
            start = None
    runs = [r for r in runs if r[1] > slices // 2] or runs
    if not runs:
        raise ValueError("no thin part along the tool's long axis: not a blade")
    a, b = max(runs, key=lambda r: r[1] - r[0])
    trim = round(trim_fraction * (b - a))
    out = []
    for k in range(a + trim, max(b - trim, a + trim + 1)):
        inside = points[which == k]
        if len(inside):
            out.append(inside[np.argmin(inside[:, 1])])
    return np.asarray(out, dtype=float)


@lru_cache(maxsize=64)
def blade_edge_of_file(mesh_path: str, mtime_ns: int) -> np.ndarray:
    """``blade_edge`` of a mesh file, cached per file version."""
    import trimesh

    return blade_edge(trimesh.load(Path(mesh_path), force="mesh", process=False))

