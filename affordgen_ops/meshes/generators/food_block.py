"""Food blocks (the cutting target): a rounded box (tofu, cheese), a bread loaf with a domed top, or a
log with a flattened underside (sausage, roll), long axis x.

Keypoint (canonical frame, long axis x):
- ``top_center``: the top surface's point above the block's centre (x = y = 0), where a knife cuts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "food_block"
STYLES = ("box", "loaf", "log")
#: Allowed values of the string parameters.
CHOICES = {"style": STYLES}


@dataclass(frozen=True)
class Params:
    style: str  #: one of STYLES
    length: float  #: along x (m)
    width: float  #: along y (m)
    height: float  #: (m)
    rounding: float  #: edge radius (m)
    dome: float  #: height of a loaf's domed crust above its straight sides, fraction of the height

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            style=str(rng.choice(STYLES)),
            length=float(rng.uniform(0.08, 0.15)),
            width=float(rng.uniform(0.04, 0.07)),
            height=float(rng.uniform(0.03, 0.06)),
            rounding=float(rng.uniform(0.003, 0.01)),
            dome=float(rng.uniform(0.3, 0.7)),
        )


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    if p.style == "box":
        solid = solids.rounded_box((p.length, p.width, p.height), p.rounding, 24)
    elif p.style == "loaf":
        # A bread loaf: the hull of a rounded slab (the tin-baked sides) and a flattened ellipsoid (the crust).
        side = 0.65 * p.height
        slab = solids.rounded_box((p.length, p.width, side), p.rounding, 16)
        slab = slab.translate((0.0, 0.0, side / 2 - p.height / 2))
        crust = Manifold.sphere(1.0, 40).scale((0.48 * p.length, 0.47 * p.width, p.dome * p.height))
        solid = Manifold.batch_hull([slab, crust.translate((0.0, 0.0, side - p.height / 2))])
    else:
        radius = p.width / 2
        body = solids.sweep(np.array([[-p.length / 2 + radius, 0, 0], [p.length / 2 - radius, 0, 0]]),
                            p.height / 2 * 1.3, radius, sides=32, normal_hint=np.array([0.0, 0.0, 1.0]))
        ends = [Manifold.sphere(1.0, 32).scale((radius, radius, p.height / 2 * 1.3)).translate((sx, 0, 0))
                for sx in (-p.length / 2 + radius, p.length / 2 - radius)]
        solid = solids.union([body, *ends])
        solid = solid.trim_by_plane((0.0, 0.0, 1.0), -p.height / 2)
    top = solids.first_hit(solid, (0.0, 0.0, 1.0), (0.0, 0.0, -1.0))
    return solid, {"top_center": top}
