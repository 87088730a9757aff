"""Saw cutting expert (cross-category, from knife cutting): the knife expert with the saw's keypoints.

The saw's handle is grasped top-down at ``handle_center``, rolled teeth-down across the longer food
block and lowered until the teeth at mid-length (``blade_edge_mid``) touch it (``knife_cut.CutExpert``).
"""

from __future__ import annotations

from affordgen_ops.experts.knife_cut import CutExpert


class SawCutExpert(CutExpert):
    pass
