"""Mug racks (the hanging target): a vertical post on a weighted base with one prong near the top,
pointing toward +x and tilted slightly upward so a mug or handbag hung by its handle stays on.

Keypoint (canonical frame, post along z, prong toward +x):
- ``prong_tip``: the end of the prong: the foremost point of its rounded tip, on the prong's axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "mug_rack"
BASE_STYLES = ("disc", "square")
#: Allowed values of the string parameters.
CHOICES = {"base_style": BASE_STYLES}


@dataclass(frozen=True)
class Params:
    base_style: str  #: one of BASE_STYLES
    base_size: float  #: base radius, or half-side of a square base (m)
    base_thickness: float  #: (m)
    post_height: float  #: (m)
    post_radius: float  #: (m)
    prong_height: float  #: height of the prong's root, fraction of the post height
    prong_length: float  #: (m)
    prong_angle: float  #: upward tilt of the prong (degrees)
    prong_radius: float  #: (m)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            base_style=str(rng.choice(BASE_STYLES)),
            base_size=float(rng.uniform(0.06, 0.09)),
            base_thickness=float(rng.uniform(0.012, 0.022)),
            post_height=float(rng.uniform(0.24, 0.36)),
            post_radius=float(rng.uniform(0.008, 0.013)),
            prong_height=float(rng.uniform(0.8, 0.93)),
            prong_length=float(rng.uniform(0.08, 0.12)),
            prong_angle=float(rng.uniform(5.0, 20.0)),
            prong_radius=float(rng.uniform(0.0045, 0.0065)),
        )


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    if p.base_style == "disc":
        base = Manifold.cylinder(p.base_thickness, p.base_size, p.base_size, 64)
    else:
        side = 2.0 * p.base_size * 0.9
        base = solids.rounded_box((side, side, p.base_thickness), 0.004, 16).translate((0, 0, p.base_thickness / 2))
    post = Manifold.cylinder(p.post_height, p.post_radius, p.post_radius, 32)
    cap = Manifold.sphere(p.post_radius, 32).translate((0.0, 0.0, p.post_height))
    root = np.array([0.0, 0.0, p.prong_height * p.post_height])
    direction = np.array([np.cos(np.radians(p.prong_angle)), 0.0, np.sin(np.radians(p.prong_angle))])
    end = root + p.prong_length * direction
    prong = solids.cylinder_between(root - 0.5 * p.post_radius * direction, end, p.prong_radius, 20)
    tip = Manifold.sphere(p.prong_radius, 20).translate(tuple(end))
    solid = solids.union([base, post, cap, prong, tip])
    return solid, {"prong_tip": end + p.prong_radius * direction}
