"""What a policy observes in a rollout: the training path, exactly.

The environment's front camera renders positions and segment labels; the points are cropped to the
task's workspace and farthest-point sampled to the policy's number of points by the episodes stage's
own function (``affordgen_ops.episodes.assemble.observation_from_camera``) when it is installed, else by
``sim.camera.process_point_cloud`` with the default crop, which is what the episodes are rendered with.
A view with fewer points than asked repeats its last point (the shape the policy was trained on).
The state is the 9 joint positions.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.sim import camera as cam


def _episodes_observation():
    try:
        from affordgen_ops.episodes.assemble import observation_from_camera
    except ImportError:
        return None
    return observation_from_camera


def point_cloud(env, num_points: int = cam.NUM_POINTS) -> np.ndarray:
    """(num_points, 3) float32 world points of the front camera's view, cropped and sampled."""
    u = env.unwrapped
    xyz, _, ids = cam.render_camera(u, u.camera_spec.uid, color=False)
    segment = cam.labels_for_ids(ids, u.segment_of_id)
    assemble = _episodes_observation()
    if assemble is not None:
        points = np.asarray(assemble(xyz, segment, num_points), dtype=np.float32)
    else:
        points = cam.process_point_cloud(xyz, None, segment, cam.DEFAULT_CROP, num_points).xyz
    points = points.reshape(-1, 3)
    if len(points) == 0:
        return np.zeros((num_points, 3), dtype=np.float32)
    if len(points) < num_points:
        points = np.concatenate([points, np.repeat(points[-1:], num_points - len(points), axis=0)])
    return np.ascontiguousarray(points[:num_points], dtype=np.float32)


def joint_state(env) -> np.ndarray:
    """(9,) float32: the 7 arm joints and the 2 fingers."""
    return env.unwrapped.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float32)
