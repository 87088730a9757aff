"""Mug pouring expert (cross-category, from teapot pouring): the teapot expert with the mug's pour lip.

The mug's handle is grasped from the side like the teapot's (``teapot_pour.side_handle_grasps``);
the mug pivots about its ``pour_lip`` (the rim point opposite the handle) until it is tilted 45
degrees with the lip inside the near edge of the cup's opening (``teapot_pour.PourExpert``).
"""

from __future__ import annotations

from affordgen_ops.experts.teapot_pour import PourExpert


class MugPourExpert(PourExpert):
    # the lip sits just inside the near edge of the opening: over the centre, the mug's body would
    # reach down into the cup
    INSET = 0.55
    HEIGHT_ABOVE_RIM_M = 0.07
