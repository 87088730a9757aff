"""Geometric measurements that canonicalisation decides with: surface samples, axes, flat supports, silhouettes.

Everything is measured on area-weighted surface samples (not vertices), so a densely tessellated
corner of a mesh weighs no more than a coarse one. Functions take plain arrays and return plain
arrays; none of them knows about categories.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage


@dataclass(frozen=True)
class SurfaceSample:
    """Area-weighted points on a mesh surface with their face normals, centred and scaled to unit RMS radius.

    ``points = (raw - centre) / radius``: cues measured on it are independent of the raw unit and offset.
    """

    points: np.ndarray  #: (N, 3) normalised positions
    normals: np.ndarray  #: (N, 3) unit face normals (orientation as in the file: may be inconsistent)
    centre: np.ndarray  #: (3,) area-weighted centroid of the surface, raw units
    radius: float  #: RMS distance of the samples from ``centre``, raw units


def sample_surface(mesh: trimesh.Trimesh, count: int, seed: int) -> SurfaceSample:
    """Sample ``count`` points uniformly by area (deterministic for a given ``seed``)."""
    points, face_index = trimesh.sample.sample_surface(mesh, count, seed=seed)
    normals = np.asarray(mesh.face_normals)[face_index]
    centre = points.mean(axis=0)
    radius = float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean()))
    return SurfaceSample((points - centre) / radius, normals, centre, radius)


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axes of a point set as rows, largest variance first, and their variances."""
    centred = points - points.mean(axis=0)
    variances, vectors = np.linalg.eigh(centred.T @ centred / len(points))
    order = np.argsort(variances)[::-1]
    axes = vectors[:, order].T
    if np.linalg.det(axes) < 0:
        axes[2] *= -1
    return axes, variances[order]


def unit(vector: np.ndarray) -> np.ndarray:
    return np.asarray(vector, dtype=float) / float(np.linalg.norm(vector))


def frame_from(up: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Rotation whose rows are the canonical x, y, z axes in raw coordinates (z = ``up``, x ~ ``forward``).

    Applied as ``canonical = R @ raw``. ``forward`` is projected onto the plane normal to ``up``.
    """
    z = unit(up)
    x = np.asarray(forward, dtype=float) - np.dot(forward, z) * z
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x = unit(x)
    return np.stack([x, np.cross(z, x), z])


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation taking ``a`` to ``b`` (both 3x3 rotations), in degrees."""
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def rotation_about_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def support_planes(mesh: trimesh.Trimesh, count: int = 6, min_fraction: float = 0.01) -> list[tuple[np.ndarray, float]]:
    """Outward normals of the largest flat faces of the convex hull, with their share of the hull's area.

    A flat base is a large hull facet whatever the mesh's tessellation, holes or loose pieces; its
    outward normal points down when the object stands on it.
    """
    try:
        hull = mesh.convex_hull
    except Exception:  # qhull fails on degenerate input; the other hypotheses still apply
        return []
    total = float(hull.area)
    planes: list[tuple[np.ndarray, float]] = []
    if len(hull.facets):
        planes.extend((unit(n), float(a) / total) for n, a in zip(hull.facets_normal, hull.facets_area, strict=True))
    grouped = set(np.concatenate(hull.facets)) if len(hull.facets) else set()
    singles = [i for i in range(len(hull.faces)) if i not in grouped]
    planes.extend((unit(hull.face_normals[i]), float(hull.area_faces[i]) / total) for i in singles)
    planes.sort(key=lambda item: -item[1])
    return [p for p in planes[:count] if p[1] >= min_fraction]


def base_normal(mesh: trimesh.Trimesh, up: np.ndarray, within_deg: float = 8.0,
                max_rise: float = 0.02) -> tuple[np.ndarray, float, float]:
    """The up direction implied by the convex hull's faces under the object (its base, if flat).

    Those are the faces whose normals lie within ``within_deg`` of ``-up`` and that rise less than
    ``max_rise`` of the height above the lowest point. Returns their area-weighted mean normal
    (negated), their share of the hull's area, and how flat they are (the mean normal's length, 1 for
    one plane). A flat base gives its exact normal; a slightly domed or faceted one (the Utah
    teapot's) the average of its facets, not the largest facet's tilt.
    """
    hull = mesh.convex_hull
    normals, areas = np.asarray(hull.face_normals), np.asarray(hull.area_faces)
    heights = np.asarray(hull.vertices) @ unit(up)
    centres = np.asarray(hull.triangles_center) @ unit(up)
    low = centres - heights.min() <= max_rise * float(np.ptp(heights))
    down = (normals @ -unit(up) > np.cos(np.radians(within_deg))) & low
    if not down.any():
        return unit(up), 0.0, 0.0
    mean = (normals[down] * areas[down, None]).sum(axis=0)
    total = float(areas[down].sum())
    return -unit(mean), total / float(hull.area), float(np.linalg.norm(mean)) / total


def revolution_axis(points: np.ndarray, normals: np.ndarray, direction: np.ndarray | None = None,
                    trim: float = 0.7) -> tuple[np.ndarray, np.ndarray, float]:
    """Axis of rotational symmetry from the line complex of surface normals (Pottmann's method).

    On a surface of revolution every normal line meets the axis: ``a . (x × n) - n . m = 0`` for the
    axis in Plücker coordinates ``(a, m)``. With ``direction`` given only the axis' position is fitted.
    The worst ``1 - trim`` of the samples (a handle, a spout) are dropped and the fit repeated.
    Returns (direction, a point on the axis, trimmed RMS residual in the points' units).
    """
    moments = np.cross(points, normals)
    keep = np.ones(len(points), dtype=bool)
    a = unit(direction) if direction is not None else np.linalg.eigh(normals.T @ normals)[1][:, 0]
    m = np.zeros(3)
    for _ in range(3):
        if direction is None:
            rows = np.hstack([moments[keep], -normals[keep]])
            _, _, vt = np.linalg.svd(rows, full_matrices=False)
            solution = vt[-1]
            norm_a = np.linalg.norm(solution[:3])
            if norm_a < 1e-9:  # a pure translation complex (e.g. only side walls): keep the normals' null axis
                direction = a
                continue
            a, m = solution[:3] / norm_a, solution[3:] / norm_a
        else:
            # m is orthogonal to a: two unknowns in the plane normal to a
            basis = frame_from(a, [1.0, 0.0, 0.0])[:2]
            lhs = normals[keep] @ basis.T
            rhs = moments[keep] @ a
            coef, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
            m = coef @ basis
        residual = np.abs(moments @ a - normals @ m)
        keep = residual <= np.quantile(residual, trim)
    point = np.cross(m, a)
    residual = np.abs(moments @ a - normals @ m)
    rms = float(np.sqrt(np.mean(np.sort(residual)[: max(1, int(trim * len(residual)))] ** 2)))
    return a, point, rms


def silhouette_holes(points: np.ndarray, resolution: int = 48) -> tuple[np.ndarray, np.ndarray, float]:
    """Openings enclosed by the silhouette of projected surface points (a handle's loop seen from the side).

    ``points`` (N, 2) must cover the surface densely (a few per pixel): a pixel is solid when a point
    falls in it, one-pixel gaps are closed, and holes smaller than 3x3 pixels are dropped as noise.
    Returns the hole mask, the pixel-centre coordinates (resolution, resolution, 2) in the input's
    units and the pixel size.
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    size = float(np.max(hi - lo)) or 1.0
    step = size / (resolution - 5)
    lo = lo - 2.0 * step
    cells = np.clip(np.floor((points - lo) / step).astype(int), 0, resolution - 1)
    image = np.zeros((resolution, resolution), dtype=bool)
    image[cells[:, 1], cells[:, 0]] = True
    image = ndimage.binary_closing(image, iterations=1, border_value=0)
    holes = ndimage.binary_fill_holes(image) & ~image
    holes = ndimage.binary_opening(holes, iterations=1)
    grid = (np.stack(np.meshgrid(np.arange(resolution), np.arange(resolution)), axis=-1) + 0.5) * step + lo
    return holes, grid, step


def mirror_yaw(points: np.ndarray, centre_xy: np.ndarray, span_deg: float = 15.0, step_deg: float = 1.0,
               max_points: int = 1500) -> float:
    """Yaw (degrees, about z) of the vertical mirror plane through ``centre_xy`` nearest to the x-z plane.

    ``points`` are already oriented with z up and x near the plane; the plane maximises the overlap of
    the points with their reflection (mean nearest-neighbour distance), searched within ``±span_deg``.
    """
    from scipy.spatial import cKDTree

    if len(points) > max_points:
        points = points[np.linspace(0, len(points) - 1, max_points).astype(int)]
    tree = cKDTree(points)
    angles = np.arange(-span_deg, span_deg + 1e-9, step_deg)
    costs = []
    rel = points.copy()
    rel[:, :2] -= centre_xy
    for angle in angles:
        normal = np.array([-np.sin(np.radians(angle)), np.cos(np.radians(angle)), 0.0])
        reflected = points - 2.0 * (rel @ normal)[:, None] * normal
        costs.append(float(np.mean(tree.query(reflected)[0])))
    costs_arr = np.asarray(costs)
    best = int(np.argmin(costs_arr))
    if 0 < best < len(angles) - 1:
        left, mid, right = costs_arr[best - 1 : best + 2]
        denom = left - 2 * mid + right
        shift = 0.5 * (left - right) / denom if denom > 1e-12 else 0.0
        return float(angles[best] + np.clip(shift, -0.5, 0.5) * step_deg)
    return float(angles[best])


def refine_revolution_axis(points: np.ndarray, normals: np.ndarray, up: np.ndarray,
                           span_deg: float = 12.0) -> np.ndarray:
    """The direction near ``up`` about which the surface is most nearly a surface of revolution.

    Minimises the trimmed line-complex residual over two tilt angles (Nelder-Mead), starting at ``up``.
    """
    from scipy.optimize import minimize

    basis = frame_from(up, [1.0, 0.0, 0.0])

    def direction(tilt: np.ndarray) -> np.ndarray:
        tx, ty = np.radians(np.clip(tilt, -span_deg, span_deg))
        return unit(basis[2] + np.tan(tx) * basis[0] + np.tan(ty) * basis[1])

    def cost(tilt: np.ndarray) -> float:
        d = direction(tilt)
        informative = np.linalg.norm(np.cross(normals, d), axis=1) > 0.3
        if informative.sum() < 20:
            return 1e3
        return revolution_axis(points[informative], normals[informative], direction=d)[2]

    result = minimize(cost, np.zeros(2), method="Nelder-Mead",
                      options={"xatol": 0.05, "fatol": 1e-6, "initial_simplex": [[0, 0], [3, 0], [0, 3]]})
    return direction(result.x)
