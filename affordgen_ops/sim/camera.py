"""The fixed front RGB-D camera and the workspace point cloud (paper, "Point Cloud Processing").

The camera stands in front of the table looking back at the robot, like the real setup's RealSense.
Its depth image becomes a point cloud in the world frame; the table, the floor and everything outside
the robot's workspace are cropped away and farthest point sampling keeps 1024 points (DP3's recipe).
Every point carries a segment label -- robot, object, goal or other -- which the simulator knows
exactly and the real pipeline gets from SAM2; the digital-cousin stage replaces points by label.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Segment labels of point-cloud points.
SEGMENT_OTHER, SEGMENT_ROBOT, SEGMENT_OBJECT, SEGMENT_GOAL = 0, 1, 2, 3
SEGMENT_NAMES = {SEGMENT_OTHER: "other", SEGMENT_ROBOT: "robot", SEGMENT_OBJECT: "object", SEGMENT_GOAL: "goal"}
#: Display colour of each segment, given to points when the camera renders no colour.
SEGMENT_COLORS = np.array([[128, 128, 128], [230, 230, 230], [40, 110, 220], [230, 150, 40]], dtype=np.uint8)
NUM_POINTS = 1024


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera looking from ``eye`` at ``target`` (world, metres); ``fov_deg`` is vertical."""

    eye: tuple[float, float, float] = (0.55, 0.0, 0.6)
    target: tuple[float, float, float] = (-0.12, 0.0, 0.08)
    width: int = 320
    height: int = 240
    fov_deg: float = 58.0
    near: float = 0.05
    far: float = 3.0
    uid: str = "front"
    #: Render colour too. Off by default: on the software Vulkan device colour costs ~4x the render time
    #: of positions and segmentation (~250 vs ~70 ms a frame), and DP3-style policies read xyz only.
    color: bool = False


@dataclass(frozen=True)
class WorkspaceCrop:
    """Axis-aligned box of the workspace (world); points outside, and the table top, are dropped."""

    lower: tuple[float, float, float] = (-0.65, -0.6, 0.004)
    upper: tuple[float, float, float] = (0.45, 0.6, 0.9)


@dataclass
class PointCloud:
    """One frame's workspace point cloud in the world frame."""

    xyz: np.ndarray  #: (N, 3) float32
    rgb: np.ndarray  #: (N, 3) uint8
    segment: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.uint8))  #: (N,) uint8 labels

    def __len__(self) -> int:
        return len(self.xyz)


FRONT_CAMERA = CameraSpec()
DEFAULT_CROP = WorkspaceCrop()


def camera_config(spec: CameraSpec = FRONT_CAMERA):
    """ManiSkill's ``CameraConfig`` for ``spec``."""
    from mani_skill.sensors.camera import CameraConfig
    from mani_skill.utils import sapien_utils

    pose = sapien_utils.look_at(eye=list(spec.eye), target=list(spec.target))
    return CameraConfig(spec.uid, pose, spec.width, spec.height, np.radians(spec.fov_deg), spec.near, spec.far)


#: Clouds up to this many points are sampled with a 3-level kd-line tree (``farthest_points``).
SMALL_CLOUD = 4096


def farthest_points(xyz: np.ndarray, num_points: int = NUM_POINTS) -> np.ndarray:
    """Indices of ``num_points`` farthest-point samples (deterministic: starts at index 0); all if fewer.

    fpsample's bucket FPS on a kd-line tree whose depth grows with the cloud: 3 levels up to
    ``SMALL_CLOUD`` points (the episodes' cast clouds, ~1,800: 20 % faster than 5, the same cover radius),
    5 up to 20,000 (the camera's ~6,000), 7 above. Training frames and closed-loop observations both
    come through here.
    """
    n = len(xyz)
    if n <= num_points:
        return np.arange(n)
    import fpsample

    h = 7 if n > 20000 else 5 if n > SMALL_CLOUD else 3
    return np.asarray(
        fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(xyz, dtype=np.float32), num_points, h, start_idx=0),
        dtype=np.int64,
    )


def process_point_cloud(
    xyz: np.ndarray,
    rgb: np.ndarray | None,
    segment: np.ndarray,
    crop: WorkspaceCrop = DEFAULT_CROP,
    num_points: int = NUM_POINTS,
) -> PointCloud:
    """Crop to the workspace, then farthest point sampling to ``num_points`` (fewer if fewer survive the crop).

    Without camera colour (``rgb`` None) every point gets its segment's display colour.
    """
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    segment = np.asarray(segment).reshape(-1)
    if rgb is None:
        rgb = SEGMENT_COLORS[np.clip(segment, 0, len(SEGMENT_COLORS) - 1)]
    keep = np.all((xyz >= np.asarray(crop.lower)) & (xyz <= np.asarray(crop.upper)), axis=1)
    xyz, rgb, segment = xyz[keep], np.asarray(rgb).reshape(-1, 3)[keep], np.asarray(segment).reshape(-1)[keep]
    idx = farthest_points(xyz, num_points)
    return PointCloud(xyz[idx], rgb[idx].astype(np.uint8), segment[idx].astype(np.uint8))


def render_camera(
    env, uid: str = FRONT_CAMERA.uid, color: bool = False
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Render one camera of a ManiSkill env: world points (M, 3), colours (M, 3) or None, entity ids (M,).

    Works whatever the env's observation mode (state-based recording renders only when asked).
    Pixels with no geometry (beyond the far plane) are dropped.
    """
    base = env.unwrapped
    camera = base.scene.sensors[uid]
    base.scene.update_render(update_sensors=True, update_human_render_cameras=False)
    camera.capture()
    images = camera.get_obs(rgb=color, depth=False, position=True, segmentation=True)
    position = images["position"][0].cpu().numpy().astype(np.float32) / 1000.0  # mm -> m, OpenGL camera frame
    seg = images["segmentation"][0, ..., 0].cpu().numpy().astype(np.int64)
    rgb = images["rgb"][0, ..., :3].cpu().numpy().astype(np.uint8) if color else None
    cam2world = camera.get_params()["cam2world_gl"][0].cpu().numpy()
    pts = position.reshape(-1, 3)
    valid = (seg.reshape(-1) != 0) & (pts[:, 2] < 0)
    world = pts[valid] @ cam2world[:3, :3].T + cam2world[:3, 3]
    return world.astype(np.float32), None if rgb is None else rgb.reshape(-1, 3)[valid], seg.reshape(-1)[valid]


def labels_for_ids(ids: np.ndarray, label_of_id: dict[int, int]) -> np.ndarray:
    """Map per-entity segmentation ids to segment labels (unknown ids are ``other``)."""
    if len(ids) == 0:
        return np.zeros(0, dtype=np.uint8)
    lut = np.zeros(max(int(ids.max()), max(label_of_id, default=0)) + 1, dtype=np.uint8)
    for k, v in label_of_id.items():
        lut[k] = v
    return lut[ids]
