"""Mug pouring (cross-category, from teapot pouring): as teapot pouring, with the mug's pour lip.

The mug is grasped by its handle and tilted over the cup until the rim point opposite the handle
(``pour_lip``, the function point) is over the cup's opening. Its start range is the mug's
(10 x 15 cm, yaw in [0, 180] degrees), handle toward the robot's side.
"""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.teapot_pour import PourEnv


@register_env(TASKS["mug-pour"].env_id, max_episode_steps=800)
class MugPourEnv(PourEnv):
    TASK = "mug-pour"
    REGION_CENTER = (-0.12, -0.1)
    YAW_OFFSET_DEG = 90.0  # the mug's handle is at +x: world yaw 90..270 puts it on the robot's side
