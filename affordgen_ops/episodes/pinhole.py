"""The task camera's geometry for the ray caster: the pose, intrinsics and resolution of ``CameraSpec``.

The same numbers SAPIEN's camera gets from ``sim.camera.camera_config`` (ManiSkill's ``look_at`` pose,
vertical field of view, square pixels, principal point at the image centre), so a ray through pixel
(u, v) is the ray SAPIEN renders that pixel along; ``tests/test_episodes_render.py`` checks them against
the environment's own camera parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from affordgen_ops.sim.camera import FRONT_CAMERA, CameraSpec


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 camera-to-world of SAPIEN's convention (x forward, y left, z up), as ManiSkill's ``look_at``."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    forward = (target - eye) / np.linalg.norm(target - eye)
    left = np.cross(up, forward)
    left /= np.linalg.norm(left)
    true_up = np.cross(forward, left)
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = forward, left, true_up, eye
    return out


#: OpenCV camera axes (x right, y down, z forward) in SAPIEN's camera frame (x forward, y left, z up).
CV_IN_SAPIEN = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Pinhole:
    """A pinhole camera: ``cam2world_cv`` (OpenCV axes) and the intrinsic matrix ``K`` of ``spec``."""

    spec: CameraSpec = FRONT_CAMERA

    @property
    def width(self) -> int:
        return self.spec.width

    @property
    def height(self) -> int:
        return self.spec.height

    @cached_property
    def intrinsic(self) -> np.ndarray:
        """``K``: fy from the vertical field of view, fx = fy, principal point at the image centre."""
        f = self.height / 2.0 / np.tan(np.radians(self.spec.fov_deg) / 2.0)
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])

    @cached_property
    def cam2world_cv(self) -> np.ndarray:
        out = look_at(self.spec.eye, self.spec.target)
        out[:3, :3] = out[:3, :3] @ CV_IN_SAPIEN
        return out

    @cached_property
    def eye(self) -> np.ndarray:
        return self.cam2world_cv[:3, 3].copy()

    @cached_property
    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) unit world directions through the pixel centres."""
        k = self.intrinsic
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        cam = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], axis=-1)
        cam /= np.linalg.norm(cam, axis=-1, keepdims=True)
        return (cam @ self.cam2world_cv[:3, :3].T).astype(np.float32)

    @cached_property
    def ray_depth_scale(self) -> np.ndarray:
        """(H, W): the camera-z depth of a point at unit distance along each pixel's ray."""
        forward = self.cam2world_cv[:3, 2]
        return (self.ray_directions @ forward).astype(np.float32)

    @cached_property
    def world2cam_cv(self) -> np.ndarray:
        return np.linalg.inv(self.cam2world_cv)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel columns, rows (float) and camera depth of world ``points`` (N, 3)."""
        world2cam = self.world2cam_cv
        cam = np.asarray(points, dtype=float) @ world2cam[:3, :3].T + world2cam[:3, 3]
        z = cam[:, 2]
        safe = np.where(z > 1e-9, z, 1e-9)
        k = self.intrinsic
        return k[0, 0] * cam[:, 0] / safe + k[0, 2], k[1, 1] * cam[:, 1] / safe + k[1, 2], z
