"""Shoe racks (the organising target): two side panels joined by horizontal shelves (slabs, optionally
tilted with a front lip) and a back rail, long axis x, open toward -y.

Keypoints (canonical frame; looking at the rack from the front, -y, left is -x):
- ``shelf_left``: where the left shoe goes: on the top surface of the uppermost shelf, centred in the
  left half of the shelf's usable width (between the left panel and the middle), mid-depth.
- ``shelf_right``: the same in the right half.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "shoe_rack"
CHOICES: dict[str, tuple[str, ...]] = {}


@dataclass(frozen=True)
class Params:
    width: float  #: along x (m)
    depth: float  #: along y (m)
    height: float  #: (m)
    shelves: int  #: number of shelves
    panel_thickness: float  #: side panels (m)
    shelf_thickness: float  #: (m)
    shelf_tilt: float  #: front-down tilt of the lower shelves (degrees)
    lip: float  #: height of a lip at each shelf's front edge (m); under 4 mm none

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            width=float(rng.uniform(0.5, 0.8)),
            depth=float(rng.uniform(0.24, 0.34)),
            height=float(rng.uniform(0.3, 0.5)),
            shelves=int(rng.integers(2, 4)),
            panel_thickness=float(rng.uniform(0.015, 0.025)),
            shelf_thickness=float(rng.uniform(0.012, 0.02)),
            shelf_tilt=float(rng.uniform(0.0, 12.0)),
            lip=float(rng.uniform(0.0, 0.02)),
        )


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    inner = p.width - 2 * p.panel_thickness
    parts = []
    for sx in (-1, 1):
        panel = solids.rounded_box((p.panel_thickness, p.depth, p.height), 0.003, 6)
        parts.append(panel.translate((sx * (p.width - p.panel_thickness) / 2, 0.0, p.height / 2)))
    levels = np.linspace(0.06, p.height - p.shelf_thickness / 2, p.shelves)
    overlap = inner + p.panel_thickness  # shelves run into the panels
    for i, z in enumerate(levels):
        top_shelf = i == len(levels) - 1
        shelf = solids.rounded_box((overlap, p.depth * 0.98, p.shelf_thickness), 0.002, 6)
        if not top_shelf and p.shelf_tilt > 0:
            shelf = shelf.rotate((-p.shelf_tilt, 0.0, 0.0))
        parts.append(shelf.translate((0.0, 0.0, float(z))))
        if p.lip >= 0.004 and not top_shelf:
            drop = np.tan(np.radians(p.shelf_tilt)) * p.depth / 2
            lip = solids.rounded_box((overlap, 0.01, p.lip + p.shelf_thickness), 0.002, 6)
            parts.append(lip.translate((0.0, -p.depth / 2 + 0.008, float(z) - drop + p.lip / 2)))
    rail = solids.rounded_box((overlap, 0.02, 0.02), 0.003, 6)
    parts.append(rail.translate((0.0, p.depth / 2 - 0.015, 0.5 * (levels[0] + levels[-1]))))
    solid = solids.union(parts)
    z_top = float(levels[-1]) + 2.0
    left = solids.first_hit(solid, (-inner / 4, 0.0, z_top), (0.0, 0.0, -1.0))
    right = solids.first_hit(solid, (inner / 4, 0.0, z_top), (0.0, 0.0, -1.0))
    return solid, {"shelf_left": left, "shelf_right": right}
