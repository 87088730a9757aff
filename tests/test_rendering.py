"""The renderer and its camera maths on synthetic cases whose answer is known in closed form."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from affordgen_ops.correspondence.rendering import (
    Camera,
    ViewRig,
    cameras_for,
    cameras_toward,
    intrinsic_from_fov,
    look_at,
    pixel_of,
    project,
    render_views,
    unproject,
    visible,
)


def _top_camera(size: int = 100, height: float = 3.0) -> Camera:
    """Camera at (0, 0, height) looking down at the origin, image up toward +y, 90 degree field of view."""
    return Camera(intrinsic_from_fov(90.0, size, size), look_at((0, 0, height), (0, 0, 0), up=(0, 1, 0)), size, size)


def test_project_known_answer() -> None:
    camera = _top_camera(size=100, height=2.0)  # focal 50 px, principal point (50, 50)
    uv, depth = project(np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]]), camera)
    np.testing.assert_allclose(uv, [[62.5, 50.0], [50.0, 37.5], [50.0, 50.0]], atol=1e-9)
    np.testing.assert_allclose(depth, [2.0, 2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(camera.position, [0, 0, 2], atol=1e-12)


def test_unproject_inverts_project() -> None:
    rng = np.random.default_rng(0)
    camera = Camera(intrinsic_from_fov(50.0, 224, 224), look_at((0.7, -0.4, 0.5), (0.0, 0.05, 0.1)), 224, 224)
    points = rng.uniform(-0.2, 0.2, size=(200, 3))
    uv, depth = project(points, camera)
    np.testing.assert_allclose(unproject(uv, depth, camera), points, atol=1e-10)


def test_pixel_of_marks_outside_points() -> None:
    camera = _top_camera(size=100)
    pix, inside = pixel_of(np.array([[0.2, 99.9], [-0.1, 3.0], [100.0, 5.0], [np.nan, 1.0]]), camera)
    assert inside.tolist() == [True, False, False, False]
    assert pix[0].tolist() == [99, 0]  # (row, column)


def test_render_box_depth_mask_and_points() -> None:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # top face at z = 0.5
    camera = _top_camera(size=100, height=3.0)
    (view,) = render_views(box, [camera])
    # the top face (half-width 0.5 at depth 2.5, focal 50 px) projects to u, v in [40, 60]: a 20 x 20 square
    assert view.mask.sum() == 20 * 20
    assert view.mask[40:60, 40:60].all()
    np.testing.assert_allclose(view.depth[view.mask], 2.5, atol=1e-5)
    np.testing.assert_allclose(view.points[view.mask][:, 2], 0.5, atol=1e-5)
    # each pixel's point projects back into that same pixel, and unprojecting its depth gives the point
    rows, cols = np.nonzero(view.mask)
    uv = np.stack([cols + 0.5, rows + 0.5], axis=1)
    np.testing.assert_allclose(unproject(uv, view.depth[rows, cols], camera), view.points[rows, cols], atol=1e-5)
    np.testing.assert_allclose(np.abs(view.normals[view.mask]), [[0, 0, 1]] * len(rows), atol=1e-6)
    assert view.rgb.shape == (100, 100, 3) and view.rgb.dtype == np.uint8
    assert (view.rgb[~view.mask] == 255).all() and (view.rgb[view.mask] < 255).all()


def test_visibility_front_and_back() -> None:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    (view,) = render_views(box, [_top_camera(size=100)])
    points = np.array([[0.1, 0.1, 0.5], [0.1, 0.1, -0.5], [3.0, 0.0, 0.5]])  # top, bottom, outside the image
    assert visible(points, view, tolerance=1e-3).tolist() == [True, False, False]


@pytest.mark.parametrize("n_views", [4, 8])
def test_rig_frames_object_in_every_view(n_views: int) -> None:
    mesh = trimesh.creation.annulus(r_min=0.03, r_max=0.05, height=0.1)
    mesh.apply_translation((0.2, -0.1, 0.05))
    cameras = cameras_for(mesh, ViewRig(n_views=n_views), image_size=112)
    assert len(cameras) == n_views
    center = (mesh.bounds[0] + mesh.bounds[1]) / 2
    corners = trimesh.bounds.corners(mesh.bounds)
    for camera in cameras:
        uv, depth = project(center[None], camera)
        np.testing.assert_allclose(uv[0], [56, 56], atol=1e-6)  # looks at the centre
        uv, depth = project(corners, camera)
        assert (depth > 0).all() and (uv >= 0).all() and (uv <= 112).all()  # whole bounding box in view
    views = render_views(mesh, cameras)
    assert all(v.mask.any() for v in views)


def test_cameras_toward_frame_a_small_sphere() -> None:
    """The zoomed re-match's cameras: each looks at the given centre from its direction, and a sphere of the
    given radius just fills ``fill`` of the half-width (focal 0.5 * size / tan(fov / 2), distance r / (fill sin))."""
    directions = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0]])
    center, radius = np.array([0.3, -0.2, 0.1]), 0.05
    cameras = cameras_toward(directions, center, radius, 112, fov_deg=40.0, fill=0.95)
    distance = radius / (0.95 * np.sin(np.radians(20.0)))
    for camera, direction in zip(cameras, directions, strict=True):
        np.testing.assert_allclose(camera.position, center + distance * direction, atol=1e-12)
        uv, depth = project(center[None], camera)
        np.testing.assert_allclose(uv[0], [56, 56], atol=1e-9)
        np.testing.assert_allclose(depth, [distance], atol=1e-12)
    # a point on the sphere's rim seen side-on from +x: the sphere's angular radius, not quite 0.95 * 56 px
    uv, _ = project((center + [0.0, radius, 0.0])[None], cameras[0])
    focal = 0.5 * 112 / np.tan(np.radians(20.0))
    np.testing.assert_allclose(abs(uv[0, 0] - 56), focal * radius / distance, atol=1e-9)
