"""Recording a demonstration from the simulator, one call per control step."""

from __future__ import annotations

import numpy as np

from affordgen_ops.demos.data import Demo, stack_points
from affordgen_ops.errors import AffordGenError


class DemoRecorder:
    """Collects a ``Demo`` from an environment, one call per control step (``Runner``'s ``on_step``)."""

    def __init__(self, env, point_cloud: bool = True) -> None:
        self.env = env
        self.point_cloud = point_cloud
        self.rows: dict[str, list[np.ndarray]] = {
            k: []
            for k in (
                "qpos",
                "qvel",
                "ee_pose",
                "gripper_width",
                "gripper_command",
                "action",
                "object_pose",
                "goal_pose",
                "points",
                "point_rgb",
                "point_segment",
            )
        }

    def __call__(self, env, action: np.ndarray) -> None:
        from affordgen_ops.sim.scene import matrix_to_pq

        u = env.unwrapped
        robot = u.agent.robot
        qpos = robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        self.rows["qpos"].append(qpos)
        self.rows["qvel"].append(robot.get_qvel()[0].cpu().numpy().astype(np.float64))
        self.rows["ee_pose"].append(np.concatenate(matrix_to_pq(u.tcp_matrix())))
        self.rows["gripper_width"].append(np.array(qpos[-2] + qpos[-1]))
        self.rows["gripper_command"].append(np.array(float(action[-1])))
        self.rows["action"].append(np.asarray(action, dtype=np.float64))
        self.rows["object_pose"].append(
            np.stack([np.concatenate(matrix_to_pq(u.object_matrix(i))) for i in range(len(u.objects))])
        )
        self.rows["goal_pose"].append(np.concatenate(matrix_to_pq(u.goal_matrix())))
        if self.point_cloud:
            pc = u.workspace_point_cloud()
            self.rows["points"].append(pc.xyz)
            self.rows["point_rgb"].append(pc.rgb)
            self.rows["point_segment"].append(pc.segment)

    def demo(self) -> Demo:
        u = self.env.unwrapped
        if not self.rows["qpos"]:
            raise AffordGenError("nothing was recorded")
        arrays = {}
        for k, rows in self.rows.items():
            if k.startswith("point"):
                arrays[k] = stack_points(rows, k)
            else:
                arrays[k] = np.stack(rows)
        asset = u.object_asset
        mesh = {
            "path": str(asset.mesh_path),
            "name": asset.name,
            "identity": asset.identity,
            "category": asset.category,
            "keypoints": {k: np.asarray(v).tolist() for k, v in asset.keypoints.items()},
        }
        extra = {"point_colors": "camera" if u.camera_spec.color else "segment", "camera": vars(u.camera_spec)}
        return Demo(
            task=u.TASK,
            control_freq=float(u.control_freq),
            joint_names=[j.get_name() for j in u.agent.robot.get_active_joints()],
            mesh=mesh,
            extra=extra,
            **arrays,
        )
