"""Teapot pouring: grasp the teapot's handle, bring the spout over the cup and tilt it (paper, appendix).

Success (``success.physical_pour_success``): a handful of small spheres start inside the teapot and run out
of its spout end when it is tilted far enough (``sim.vessel``: the spout and the liquid found on the mesh,
not the transferred ``spout_tip``); at least half of them must land inside the cup. The keypoint verdict
recorded beside it (``success.pour_success``): the spout tip (the task's function point) lies above the cup's
opening, no more than 15 cm over the rim, the teapot tilted toward its spout by at least 30 degrees,
and still held. The teapot starts in a 20 x 20 cm square, yaw in [0, 180] degrees (handle facing the
robot's side at every yaw); the cup stands fixed to the robot's left.
"""

from __future__ import annotations

import numpy as np
import sapien
import sapien.physx as physx
from mani_skill.utils.registration import register_env

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.goals import Cup, build_goal
from affordgen_ops.sim.scene import AffordGenEnv, Region
from affordgen_ops.sim.success import (
    PhysicalPourState,
    PourState,
    Verdict,
    apply,
    physical_pour_success,
    pour_direction,
    pour_success,
)
from affordgen_ops.sim.vessel import LIQUID_BIT, Liquid, LiquidSpec, pour_tilt_deg, vessel_geometry_of_file

CUP_POSITION = (0.06, 0.17)


class PourEnv(AffordGenEnv):
    """Shared by teapot-pour and mug-pour: the function point must end over the cup, tilted toward it."""

    REGION_CENTER = (-0.03, -0.12)
    YAW_OFFSET_DEG = -90.0
    cup = Cup()
    liquid_spec = LiquidSpec()

    def _build_goal(self) -> None:
        self.goal = build_goal(self.scene, self.cup, sapien.Pose(p=[*CUP_POSITION, 0.0]), name="cup")
        body = self.goal._objs[0].find_component_by_type(physx.PhysxRigidStaticComponent)
        for shape in body.collision_shapes:  # the liquid's spheres meet the cup (and nothing else)
            groups = list(shape.get_collision_groups())
            groups[0] |= LIQUID_BIT
            shape.set_collision_groups(groups)
        self.liquid = Liquid(self.scene, self.liquid_spec)

    def _initialize_episode(self, env_idx, options: dict) -> None:
        super()._initialize_episode(env_idx, options)
        self.liquid.reset(self._vessel_geometry(), self.object_poses0[0])

    def _vessel_geometry(self):
        """The held mesh's vessel (``vessel.vessel_geometry_of_file``: cached per file version)."""
        path = self.object_asset.mesh_path
        return vessel_geometry_of_file(str(path), self.task_spec.category, path.stat().st_mtime_ns,
                                       self.liquid_spec)

    def pour_tilt_deg(self, function_point: np.ndarray, max_tilt_deg: float) -> float | None:
        """The least tilt toward ``function_point`` at which the held vessel's liquid is all let out
        (``vessel.pour_tilt_deg``, on the liquid found on this mesh), at most ``max_tilt_deg``: a mug's rim
        needs far more than a teapot's spout, so a skill replayed from another vessel is carried on to it."""
        return pour_tilt_deg(self._vessel_geometry(), pour_direction(function_point), 1.0, max_tilt_deg)

    def _after_control_step(self) -> None:
        obj = self.objects[0]._objs[0]
        body = obj.find_component_by_type(physx.PhysxRigidDynamicComponent)
        self.liquid.step(self.object_matrix(), body)

    def physical_verdict(self) -> Verdict:
        positions = self.liquid.positions()[: self.liquid.released]
        return physical_pour_success(
            PhysicalPourState(positions, self.liquid_spec.count, self.goal_matrix(),
                              self.cup.rim_radius - self.cup.wall, self.cup.height)
        )

    def _object_regions(self) -> list[Region]:
        return [Region(self.REGION_CENTER, self.task_spec.pose_range, self.YAW_OFFSET_DEG)]

    def rim_center(self) -> np.ndarray:
        return apply(self.goal_matrix(), self.cup.keypoints()["rim_center"])

    def evaluate_state(self) -> Verdict:
        point = self.object_asset.keypoint(self.task_spec.function_point)
        return pour_success(
            PourState(
                object_pose=self.object_matrix(),
                function_point=point,
                pour_direction=pour_direction(point),
                rim_center=self.rim_center(),
                rim_radius=self.cup.rim_radius,
                held=self.is_grasping(),
            )
        )


@register_env(TASKS["teapot-pour"].env_id, max_episode_steps=800)
class TeapotPourEnv(PourEnv):
    TASK = "teapot-pour"
