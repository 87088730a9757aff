"""Multi-view RGB-D rendering of a mesh on the CPU, and the camera maths to go between pixels and 3D.

Correspondence renders the source and the target mesh from the same camera poses with one renderer, so
that a feature extractor sees both the same way. open3d's ``RaycastingScene`` casts one ray per pixel
(no display, no GPU): it gives depth, the surface point and its normal; RGB is shaded from the normals
(grey two-sided Lambert under a head light and a key light) so that the features see the shape.

Conventions (OpenCV): a camera looks along its +z, x to the right of the image, y down. Pixel (row r,
column c) covers the continuous image coordinates ``[c, c+1) x [r, r+1)``, its centre is ``(c+0.5, r+0.5)``.
Depth is the z coordinate in the camera frame (not the distance along the ray).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: ``intrinsic`` (3x3) and ``world_to_camera`` (4x4), image ``width`` x ``height``."""

    intrinsic: np.ndarray
    world_to_camera: np.ndarray
    width: int
    height: int

    @property
    def camera_to_world(self) -> np.ndarray:
        return np.linalg.inv(self.world_to_camera)

    @property
    def position(self) -> np.ndarray:
        return self.camera_to_world[:3, 3]


@dataclass(frozen=True)
class ViewRig:
    """Camera poses around an object, as directions from its centre; the same rig frames every mesh.

    Elevations are cycled over the azimuths (8 views with elevations (20, 50): azimuth 0 at 20 degrees,
    45 at 50, 90 at 20, ...), so a few views see every side from two heights.
    """

    n_views: int = 8
    elevations_deg: tuple[float, ...] = (20.0, 50.0)
    azimuth_offset_deg: float = 0.0
    fov_deg: float = 40.0
    #: Camera distance is set so that the bounding sphere fills this fraction of the image's half-width.
    fill: float = 0.95


@dataclass
class RenderedView:
    """One rendered view: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) z-depth (0 off the mesh), ``mask`` (H, W)
    bool, ``points`` (H, W, 3) and ``normals`` (H, W, 3) in the mesh's frame, ``face_ids`` (H, W) int (-1 off)."""

    camera: Camera
    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    face_ids: np.ndarray


def intrinsic_from_fov(fov_deg: float, width: int, height: int) -> np.ndarray:
    """Square-pixel intrinsics whose horizontal field of view is ``fov_deg``, principal point at the centre."""
    focal = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    return np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``world_to_camera`` of a camera at ``eye`` looking at ``target``, image "up" toward ``up``."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight along ``up``: pick any perpendicular
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]) if abs(forward[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = rotation
    world_to_camera[:3, 3] = -rotation @ eye
    return world_to_camera


def rig_directions(rig: ViewRig) -> np.ndarray:
    """Unit vectors from the object centre toward each camera, (n_views, 3)."""
    dirs = []
    for k in range(rig.n_views):
        az = math.radians(rig.azimuth_offset_deg + 360.0 * k / rig.n_views)
        el = math.radians(rig.elevations_deg[k % len(rig.elevations_deg)])
        dirs.append([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return np.asarray(dirs)


def rig_cameras(rig: ViewRig, center: Sequence[float], radius: float, image_size: int) -> list[Camera]:
    """Cameras of ``rig`` around a bounding sphere (``center``, ``radius``), each looking at the centre."""
    return cameras_toward(rig_directions(rig), center, radius, image_size, rig.fov_deg, rig.fill)


def cameras_toward(directions: np.ndarray, center: Sequence[float], radius: float, image_size: int,
                   fov_deg: float = 40.0, fill: float = 0.95) -> list[Camera]:
    """One camera per unit ``direction`` (from ``center`` toward the camera), framing the sphere (``center``,
    ``radius``): the whole object for a rig, or a small sphere around a keypoint for a zoomed re-match."""
    center = np.asarray(center, dtype=float)
    intrinsic = intrinsic_from_fov(fov_deg, image_size, image_size)
    distance = radius / (fill * math.sin(math.radians(fov_deg) / 2))
    cameras = []
    for direction in np.asarray(directions, dtype=float).reshape(-1, 3):
        up = (0.0, 0.0, 1.0) if abs(direction[2]) < 0.999 else (1.0, 0.0, 0.0)
        cameras.append(Camera(intrinsic, look_at(center + distance * direction, center, up), image_size, image_size))
    return cameras


def bounding_sphere(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float]:
    """Centre (the bounding box's) and radius (half its diagonal) that frame ``mesh`` in every view."""
    lo, hi = mesh.bounds
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)


def cameras_for(mesh: trimesh.Trimesh, rig: ViewRig, image_size: int) -> list[Camera]:
    center, radius = bounding_sphere(mesh)
    return rig_cameras(rig, center, radius, image_size)


# --------------------------------------------------------------------------------------------
# Projection and unprojection
# --------------------------------------------------------------------------------------------


def project(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) to continuous pixel coordinates (N, 2) as (u=column, v=row), and z-depths (N,)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    cam = points @ camera.world_to_camera[:3, :3].T + camera.world_to_camera[:3, 3]
    depth = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        homogeneous = cam @ camera.intrinsic.T
        uv = homogeneous[:, :2] / homogeneous[:, 2:3]
    return uv, depth


def unproject(uv: np.ndarray, depth: np.ndarray, camera: Camera) -> np.ndarray:
    """Continuous pixel coordinates (N, 2) and z-depths (N,) back to world points (N, 3)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    depth = np.asarray(depth, dtype=float).reshape(-1)
    rays = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ np.linalg.inv(camera.intrinsic).T
    cam = rays * depth[:, None]
    return cam @ camera.camera_to_world[:3, :3].T + camera.camera_to_world[:3, 3]


def pixel_of(uv: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Integer (row, column) of the pixel containing each continuous coordinate, and whether it is inside."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    inside = np.all(np.isfinite(uv), axis=1)
    safe = np.where(inside[:, None], uv, -1.0)
    col = np.floor(safe[:, 0]).astype(int)
    row = np.floor(safe[:, 1]).astype(int)
    inside &= (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    return np.stack([row, col], axis=1), inside


def visible(points: np.ndarray, view: RenderedView, tolerance: float) -> np.ndarray:
    """Which world points are seen in ``view``: in the image, in front, and not behind the rendered surface.

    ``tolerance`` (same unit as the mesh) absorbs the gap between a point near the surface and the depth
    of the pixel it falls in.
    """
    uv, depth = project(points, view.camera)
    pix, inside = pixel_of(uv, view.camera)
    out = np.zeros(len(uv), dtype=bool)
    idx = np.flatnonzero(inside & (depth > 0))
    rows, cols = pix[idx, 0], pix[idx, 1]
    hit = view.mask[rows, cols]
    out[idx] = hit & (depth[idx] <= view.depth[rows, cols] + tolerance)
    return out


# --------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Shading:
    """Grey two-sided Lambert shading; the background is a flat grey the features learn to ignore."""

    albedo: float = 0.85
    ambient: float = 0.25
    head_light: float = 0.55
    key_light: float = 0.35
    #: Key light direction in the camera frame (up-left of the camera), normalised on use.
    key_direction: tuple[float, float, float] = (-0.4, -0.6, -0.7)
    background: tuple[int, int, int] = (255, 255, 255)


def _camera_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ray origins and directions in the world frame; directions have camera-z length 1."""
    cols, rows = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    uv = np.stack([cols.ravel(), rows.ravel()], axis=1)
    dirs_cam = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ np.linalg.inv(camera.intrinsic).T
    c2w = camera.camera_to_world
    dirs = dirs_cam @ c2w[:3, :3].T
    origins = np.broadcast_to(c2w[:3, 3], dirs.shape)
    return origins, dirs


def render_views(mesh: trimesh.Trimesh, cameras: Sequence[Camera],
                 shading: Shading | None = None) -> list[RenderedView]:
    """Ray-cast ``mesh`` from each camera: RGB-D, mask, surface points and normals per pixel."""
    import open3d as o3d

    shading = shading or Shading()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
    views = []
    for camera in cameras:
        origins, dirs = _camera_rays(camera)
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        hits = scene.cast_rays(o3d.core.Tensor(rays))
        t_hit = hits["t_hit"].numpy().astype(np.float64)
        face_ids = hits["primitive_ids"].numpy().astype(np.int64)
        mask = np.isfinite(t_hit)
        face_ids = np.where(mask, face_ids, -1)
        depth = np.where(mask, t_hit, 0.0)  # directions have camera-z length 1, so t is the z-depth
        points = origins + dirs * depth[:, None]
        normals = np.zeros_like(points)
        normals[mask] = face_normals[face_ids[mask]]
        rgb = _shade(normals, dirs, mask, camera, shading)
        h, w = camera.height, camera.width
        views.append(RenderedView(
            camera=camera,
            rgb=rgb.reshape(h, w, 3),
            depth=depth.reshape(h, w).astype(np.float32),
            mask=mask.reshape(h, w),
            points=points.reshape(h, w, 3),
            normals=normals.reshape(h, w, 3),
            face_ids=face_ids.reshape(h, w),
        ))
    return views


def _shade(normals: np.ndarray, dirs: np.ndarray, mask: np.ndarray, camera: Camera, shading: Shading) -> np.ndarray:
    view_dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    key = np.asarray(shading.key_direction, dtype=float)
    key = camera.camera_to_world[:3, :3] @ (key / np.linalg.norm(key))
    head = np.abs(np.einsum("ij,ij->i", normals, view_dirs))  # two-sided: open and mirrored meshes shade alike
    key_term = np.abs(normals @ key)
    value = shading.albedo * (shading.ambient + shading.head_light * head + shading.key_light * key_term)
    value = np.clip(value, 0.0, 1.0) * 255.0
    rgb = np.empty((len(mask), 3), dtype=np.uint8)
    rgb[:] = np.asarray(shading.background, dtype=np.uint8)
    rgb[mask] = np.round(value[mask])[:, None].astype(np.uint8)
    return rgb


def render_mesh(mesh: trimesh.Trimesh, rig: ViewRig | None = None, image_size: int = 224,
                shading: Shading | None = None) -> list[RenderedView]:
    """Render ``mesh`` from ``rig`` framed on its own bounding sphere (the same rig for source and target)."""
    rig = rig or ViewRig()
    return render_views(mesh, cameras_for(mesh, rig, image_size), shading)
