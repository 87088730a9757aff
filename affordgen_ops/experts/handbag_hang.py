"""Handbag hanging expert (cross-category, from mug hanging): top-down grasp of the handle, then as the mug.

The gripper comes down on the top of the handle's arch (``handle_grip``), closing across the bar; the
handle's opening (``handle_hole``) is threaded onto the prong and the bag released to hang
(``mug_hang.HangExpert``). The hand stays above the arch, so the prong passes below it.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.experts.knife_cut import top_down_grasps
from affordgen_ops.experts.mug_hang import HangExpert
from affordgen_ops.sim.mug_hang import LOOP_AXIS


class HandbagHangExpert(HangExpert):
    LIFT_M = 0.08

    def grasp_candidates(self) -> list[np.ndarray]:
        grip = self.asset.keypoint(self.spec.affording_point)
        return top_down_grasps(self.mesh, grip, closing=LOOP_AXIS)  # across the strap: the loop lies in x-z
