"""A hole keypoint placed where the hole is: the point of most clearance inside the loop around it.

A handle's hole (``handle_hole``) is empty space, which image features see least well: its votes land on
the rim of the hole, on the handle or on the body around it, and their confidence is the lowest of any
keypoint (0.06-0.4 on generated mugs, 0.08 on ``mug_c``). What the hole is *for* is geometric: a prong
must pass through it, so the right point is the one farthest from the surface in the loop's plane while
still enclosed by the loop. ``refine_hole`` finds it near the transferred estimate: the mesh's section
by the loop's plane through the estimate, a 1 mm grid around it, and on that grid the point enclosed on
all four sides by the section (the body's wall, the handle, the handle's top and bottom) with the most
clearance, less a small pull toward the estimate so that the nearest hole wins. Where no enclosed point
clears the surface by ``min_clearance`` (a handle with no hole, a section that does not close), the
estimate is kept.
"""

from __future__ import annotations

import numpy as np
import trimesh

#: Keypoints that name a hole, and the normal of the plane their loop lies in (canonical frame: mug and
#: handbag loops lie in the x-z plane, ``sim.mug_hang.LOOP_AXIS``).
HOLE_KEYPOINTS: dict[str, tuple[float, float, float]] = {"handle_hole": (0.0, 1.0, 0.0)}


def _section_points(mesh: trimesh.Trimesh, origin: np.ndarray, normal: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` along the mesh's section by the plane (3D, world of the mesh)."""
    section = mesh.section(plane_origin=origin, plane_normal=normal)
    if section is None:
        return np.zeros((0, 3))
    out = []
    for a, b in section.vertices[section.vertex_nodes] if len(section.vertex_nodes) else []:
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)) + 1)
        out.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    return np.vstack(out) if out else np.zeros((0, 3))


def refine_hole(mesh: trimesh.Trimesh, estimate: np.ndarray, normal=(0.0, 1.0, 0.0), radius: float = 0.03,
                step: float = 0.001, band: float = 0.002, min_clearance: float = 0.004,
                pull: float = 0.1) -> tuple[np.ndarray, float]:
    """The hole's centre near ``estimate`` (canonical frame) and its clearance (m); (estimate, 0) if none.

    ``radius``: how far from the estimate the centre may be; ``band``: half width of the strip a grid
    point looks along for the section on each side; ``pull``: metres of clearance given up per metre
    away from the estimate.
    """
    from scipy.spatial import cKDTree

    estimate = np.asarray(estimate, dtype=float)
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    # two in-plane axes: for the x-z loop plane, x and z
    u = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    points = _section_points(mesh, estimate, n, step / 2)
    if len(points) < 10:
        return estimate, 0.0
    rel = points - estimate
    flat = np.stack([rel @ u, rel @ v], axis=1)
    flat = flat[np.linalg.norm(flat, axis=1) < 3 * radius]
    if len(flat) < 10:
        return estimate, 0.0
    tree = cKDTree(flat)
    ticks = np.arange(-radius, radius + step / 2, step)
    grid = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    grid = grid[np.linalg.norm(grid, axis=1) <= radius]
    clearance, _ = tree.query(grid)
    enclosed = np.ones(len(grid), dtype=bool)
    for axis in (0, 1):  # a section point on both sides along each in-plane axis, within the band
        other = 1 - axis
        for sign in (1.0, -1.0):
            side = np.zeros(len(grid), dtype=bool)
            order = np.argsort(flat[:, other])
            coords = flat[order, other]
            for i, g in enumerate(grid):
                lo, hi = np.searchsorted(coords, [g[other] - band, g[other] + band])
                if hi > lo:
                    side[i] = np.any(sign * (flat[order[lo:hi], axis] - g[axis]) > 0)
            enclosed &= side
    score = clearance - pull * np.linalg.norm(grid, axis=1)
    score[~enclosed | (clearance < min_clearance)] = -np.inf
    best = int(np.argmax(score))
    if not np.isfinite(score[best]):
        return estimate, 0.0
    g = grid[best]
    return estimate + g[0] * u + g[1] * v, float(clearance[best])
