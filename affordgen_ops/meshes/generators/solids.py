"""Watertight building blocks for the mesh generators, all as manifold3d solids.

Every generated object is a boolean union (and difference) of the solids made here, never a
concatenation of overlapping parts, so the result is one closed, oriented 2-manifold that physics
(convex decomposition), rendering and ray queries can trust. The shapes a generator needs are few:
a revolved profile (bodies of mugs, cups, teapots), a loft through same-sized cross-section rings
(blades, handles, shoes, bags), a tube swept along a path (handles, spouts, prongs) and rounded boxes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold, Mesh64, OpType

#: A function of the path parameter t in [0, 1] giving a value per sample (radius, thickness, ...).
Profile = Callable[[np.ndarray], np.ndarray]


class SolidError(RuntimeError):
    """A primitive came out empty or invalid: a generator bug for these parameters, not bad user input."""


def _check(solid: Manifold, what: str) -> Manifold:
    if solid.is_empty():
        raise SolidError(f"{what} produced an empty solid ({solid.status()})")
    return solid


def from_arrays(vertices: np.ndarray, faces: np.ndarray, what: str = "mesh") -> Manifold:
    """A manifold3d solid from vertex and face arrays, flipping the winding if the volume came out negative."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.uint32)
    tri = vertices[faces]
    signed = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0
    if signed < 0:
        faces = np.ascontiguousarray(faces[:, ::-1])
    return _check(Manifold(Mesh64(vert_properties=vertices, tri_verts=faces)), what)


def to_trimesh(solid: Manifold) -> trimesh.Trimesh:
    """The solid as a trimesh (float64 vertices, faces exactly as manifold3d wrote them)."""
    mesh = solid.to_mesh64()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)


def drop_debris(solid: Manifold, min_volume: float = 1e-9) -> Manifold:
    """The solid without numerical slivers (pieces under ``min_volume`` m^3, 1 mm^3 by default).

    Booleans of nearly touching surfaces can leave specks of 1e-12 m^3 beside the real body; they are
    nothing a physics engine or a renderer should see.
    """
    parts = solid.decompose()
    if len(parts) <= 1:
        return solid
    keep = [part for part in parts if part.volume() >= min_volume]
    return union(keep) if keep else solid


def union(parts: Sequence[Manifold]) -> Manifold:
    return _check(Manifold.batch_boolean(list(parts), OpType.Add), "union")


def subtract(solid: Manifold, cutters: Sequence[Manifold]) -> Manifold:
    return _check(Manifold.batch_boolean([solid, *cutters], OpType.Subtract), "difference")


# ------------------------------------------------------------------------------------------------
# 2D helpers
# ------------------------------------------------------------------------------------------------


def superellipse(a: float, b: float, exponent: float, count: int, start: float = 0.0) -> np.ndarray:
    """(count, 2) counter-clockwise points of |x/a|^n + |y/b|^n = 1 (n=2 an ellipse, larger is boxier)."""
    theta = start + np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    p = 2.0 / exponent
    return np.stack([a * np.sign(c) * np.abs(c) ** p, b * np.sign(s) * np.abs(s) ** p], axis=1)


def ccw(polygon: np.ndarray) -> np.ndarray:
    """The polygon with counter-clockwise orientation (positive area), as CrossSection's fill rule needs."""
    polygon = np.asarray(polygon, dtype=float)
    x, y = polygon[:, 0], polygon[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return polygon if area > 0 else polygon[::-1].copy()


# ------------------------------------------------------------------------------------------------
# Solids
# ------------------------------------------------------------------------------------------------


def revolve(profile_rz: np.ndarray, segments: int) -> Manifold:
    """Revolve a closed (r, z) polygon (r >= 0) about the z axis."""
    section = CrossSection([ccw(np.asarray(profile_rz, dtype=float))])
    return _check(Manifold.revolve(section, circular_segments=segments), "revolve")


def extrude_z(polygon_xy: np.ndarray, z0: float, z1: float) -> Manifold:
    """A vertical prism over a simple polygon, from z0 to z1."""
    section = CrossSection([ccw(np.asarray(polygon_xy, dtype=float))])
    return _check(Manifold.extrude(section, z1 - z0).translate((0.0, 0.0, z0)), "extrude")


def loft(sections: Sequence[np.ndarray], closed: bool = False) -> Manifold:
    """A solid through a sequence of 3D rings with the same vertex count and ordering.

    Consecutive rings are joined by quads; an open loft is capped at both ends by a fan from each end
    ring's centroid, a closed loft joins the last ring back to the first (a torus-like ring). The rings
    must not intersect each other: that is the caller's geometry.
    """
    rings = [np.asarray(s, dtype=float) for s in sections]
    count = rings[0].shape[0]
    if any(r.shape != (count, 3) for r in rings) or len(rings) < 2:
        raise SolidError("loft needs at least two rings of the same (k, 3) shape")
    vertices = [np.concatenate(rings, axis=0)]
    n = len(rings)
    k = np.arange(count)
    faces = []
    spans = n if closed else n - 1
    for i in range(spans):
        a = i * count
        b = ((i + 1) % n) * count
        faces.append(np.stack([a + k, b + k, b + (k + 1) % count], axis=1))
        faces.append(np.stack([a + k, b + (k + 1) % count, a + (k + 1) % count], axis=1))
    if not closed:
        first = n * count
        last = n * count + 1
        vertices.append(rings[0].mean(axis=0)[None])
        vertices.append(rings[-1].mean(axis=0)[None])
        faces.append(np.stack([np.full(count, first), k, (k + 1) % count], axis=1))
        tail = (n - 1) * count
        faces.append(np.stack([np.full(count, last), tail + (k + 1) % count, tail + k], axis=1))
    return from_arrays(np.concatenate(vertices, axis=0), np.concatenate(faces, axis=0), "loft")


def path_frames(
    path: np.ndarray,
    normal_hint: np.ndarray | None = None,
    plane_normal: np.ndarray | None = None,
    closed: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangents, normals and binormals along a polyline.

    With ``plane_normal`` (a path lying in a plane) the binormal is that fixed normal, so the section
    never twists; otherwise the frames are rotation-minimising (parallel transport of ``normal_hint``).
    """
    path = np.asarray(path, dtype=float)
    tangents = np.roll(path, -1, axis=0) - np.roll(path, 1, axis=0) if closed else np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    if plane_normal is not None:
        binormal = np.asarray(plane_normal, dtype=float) / np.linalg.norm(plane_normal)
        normals_fixed = np.cross(binormal, tangents)
        normals_fixed /= np.linalg.norm(normals_fixed, axis=1, keepdims=True)
        return tangents, normals_fixed, np.cross(tangents, normals_fixed)
    hint = np.array([0.0, 0.0, 1.0]) if normal_hint is None else np.asarray(normal_hint, dtype=float)
    if abs(float(np.dot(hint, tangents[0]))) > 0.95:
        hint = np.array([1.0, 0.0, 0.0]) if abs(tangents[0][0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    normal = hint - np.dot(hint, tangents[0]) * tangents[0]
    normal /= np.linalg.norm(normal)
    normals = [normal]
    for i in range(1, len(path)):
        n = normals[-1] - np.dot(normals[-1], tangents[i]) * tangents[i]
        normals.append(n / np.linalg.norm(n))
    normals_arr = np.array(normals)
    binormals = np.cross(tangents, normals_arr)
    return tangents, normals_arr, binormals


def sweep(
    path: np.ndarray,
    half_width_n: np.ndarray | float,
    half_width_b: np.ndarray | float | None = None,
    sides: int = 16,
    normal_hint: np.ndarray | None = None,
    exponent: float = 2.0,
    plane_normal: np.ndarray | None = None,
    closed: bool = False,
) -> Manifold:
    """A tube with an elliptical (or superelliptical) section along a polyline, or a ring when ``closed``.

    ``half_width_n`` is the semi-axis along the frame normal (in the path's plane when ``plane_normal``
    is given), ``half_width_b`` along the binormal (``plane_normal`` itself); both may vary per path
    sample (tapered spouts).
    """
    path = np.asarray(path, dtype=float)
    count = len(path)
    a = np.broadcast_to(np.asarray(half_width_n, dtype=float), (count,))
    b = a if half_width_b is None else np.broadcast_to(np.asarray(half_width_b, dtype=float), (count,))
    _, normals, binormals = path_frames(path, normal_hint, plane_normal, closed)
    unit = superellipse(1.0, 1.0, exponent, sides)
    rings = [
        path[i] + np.outer(unit[:, 0] * a[i], normals[i]) + np.outer(unit[:, 1] * b[i], binormals[i])
        for i in range(count)
    ]
    return loft(rings, closed=closed)


def rounded_box(size: Sequence[float], radius: float, segments: int = 12) -> Manifold:
    """An axis-aligned box centred on the origin with all edges rounded (hull of eight spheres)."""
    half = np.asarray(size, dtype=float) / 2.0
    radius = float(min(radius, *(half * 0.999)))
    inner = half - radius
    ball = Manifold.sphere(radius, segments)
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3)).T.reshape(-1, 3)
    corners = [ball.translate(tuple(inner * s)) for s in signs]
    return _check(Manifold.batch_hull(corners), "rounded box")


def cylinder_between(p0: np.ndarray, p1: np.ndarray, radius: float, segments: int = 24) -> Manifold:
    """A round cylinder with its axis from p0 to p1."""
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    return sweep(np.stack([p0, p1]), radius, sides=segments)


# ------------------------------------------------------------------------------------------------
# Queries
# ------------------------------------------------------------------------------------------------


def ray_hits(solid: Manifold, origin: Sequence[float], direction: Sequence[float], length: float = 10.0) -> np.ndarray:
    """Where a ray meets the solid's surface, nearest first, as an (n, 3) array."""
    origin = np.asarray(origin, dtype=float)
    direction = np.asarray(direction, dtype=float)
    direction = direction / np.linalg.norm(direction)
    hits = solid.ray_cast(tuple(origin), tuple(origin + direction * length))
    if not hits:
        return np.zeros((0, 3))
    return np.array([np.asarray(h.position, dtype=float) for h in hits])


def first_hit(solid: Manifold, origin: Sequence[float], direction: Sequence[float], index: int = 0) -> np.ndarray:
    """The ``index``-th surface point along a ray; raises ``SolidError`` if the ray misses."""
    hits = ray_hits(solid, origin, direction)
    if len(hits) <= index:
        raise SolidError(f"ray from {np.round(origin, 4)} along {np.round(direction, 3)} met {len(hits)} surfaces")
    return hits[index]


def smoothstep(edge0: float, edge1: float, x: np.ndarray | float) -> np.ndarray:
    """0 below edge0, 1 above edge1 (edges may be reversed), a cubic in between."""
    t = np.clip((np.asarray(x, dtype=float) - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# ------------------------------------------------------------------------------------------------
# Shared shapes
# ------------------------------------------------------------------------------------------------

#: Side-handle outlines a mug or teapot may have.
HANDLE_STYLES = ("round", "square", "ear")


def side_handle_path(
    wall_x: Callable[[np.ndarray], np.ndarray],
    z_top: float,
    z_bottom: float,
    reach: float,
    style: str,
    inset: float,
    count: int = 40,
) -> np.ndarray:
    """Centre line of a loop handle on the +x side of a body, in the xz plane, (n, 3).

    The loop leaves the wall horizontally at ``z_top``, reaches ``reach`` beyond the wall at mid-height
    and returns to the wall at ``z_bottom``; both ends run ``inset`` into the wall so the union buries
    them. ``wall_x(z)`` is the body's outer radius at height z. Styles: ``round`` (an ellipse),
    ``square`` (a superellipse, a D-shaped grip) and ``ear`` (wider at the top, like a cup's ear).
    """
    theta = np.linspace(np.pi / 2, -np.pi / 2, count)
    c, s = np.cos(theta), np.sin(theta)
    if style == "round":
        ex, ez = c, s
    elif style == "square":
        ex, ez = np.abs(c) ** 0.5, np.sign(s) * np.abs(s) ** 0.5
    elif style == "ear":
        ex, ez = c * (1.0 + 0.35 * s), s
    else:
        raise SolidError(f"unknown handle style {style!r}")
    zc, half = (z_top + z_bottom) / 2.0, (z_top - z_bottom) / 2.0
    z = zc + half * ez
    x = wall_x(z) + reach * ex
    top = np.array([[wall_x(np.array([z_top]))[0] - inset * f, 0.0, z_top] for f in (1.0, 0.5)])
    bottom = np.array([[wall_x(np.array([z_bottom]))[0] - inset * f, 0.0, z_bottom] for f in (0.5, 1.0)])
    return np.concatenate([top, np.stack([x, np.zeros_like(x), z], axis=1)[1:-1], bottom])
