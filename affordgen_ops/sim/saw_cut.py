"""Saw cutting (cross-category, from knife cutting): as knife cutting, with the saw's teeth.

Success is ``success.cut_success`` with the saw's ``blade_edge_mid`` (teeth at mid-length). The saw
starts in the knife's range (20 x 20 cm, yaw in [0, 90] degrees), handle toward the robot; the food
block is longer, as a saw is.
"""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.goals import FoodBlock
from affordgen_ops.sim.knife_cut import CutEnv


@register_env(TASKS["saw-cut"].env_id, max_episode_steps=800)
class SawCutEnv(CutEnv):
    TASK = "saw-cut"
    REGION_CENTER = (-0.17, -0.14)
    food = FoodBlock(half_size=(0.09, 0.04, 0.025))
