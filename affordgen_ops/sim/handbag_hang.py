"""Handbag hanging (cross-category, from mug hanging): as mug hanging, with the bag's handle.

The bag is grasped at the top of its handle and the handle's opening (``handle_hole``) threaded onto
the rack's prong; success is ``success.hang_success`` as for the mug. It starts in the mug's range
(10 x 15 cm, yaw in [0, 180] degrees).
"""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from affordgen_ops.conventions import TASKS
from affordgen_ops.sim.goals import MugRack
from affordgen_ops.sim.mug_hang import HangEnv


@register_env(TASKS["handbag-hang"].env_id, max_episode_steps=800)
class HandbagHangEnv(HangEnv):
    TASK = "handbag-hang"
    REGION_CENTER = (-0.14, -0.16)
    YAW_OFFSET_DEG = 0.0
    rack = MugRack(post_height=0.42, prong_length=0.16, prong_radius=0.007)  # a bag hangs lower than a mug
