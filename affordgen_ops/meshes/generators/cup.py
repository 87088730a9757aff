"""Cups (the pouring target): a revolved, handle-less vessel with a flat closed base and a cavity open at
the top; tumbler, flared or bowl-like profiles, optionally on a low foot ring.

Keypoint (canonical frame, symmetric about z, opening up):
- ``rim_center``: centre of the opening, in the plane of the rim's top (in the air, on the axis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "cup"
_SEGMENTS = 48
CHOICES: dict[str, tuple[str, ...]] = {}


@dataclass(frozen=True)
class Params:
    radius: float  #: outer radius at the base (m)
    height: float  #: (m)
    flare: float  #: top radius / base radius
    bowl: float  #: how much the wall bows outward (a tea bowl) rather than running straight
    wall: float  #: wall thickness (m)
    base_thickness: float  #: (m)
    foot: float  #: height of a foot ring under the base (m); under 2 mm none

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            radius=float(rng.uniform(0.026, 0.04)),
            height=float(rng.uniform(0.06, 0.11)),
            flare=float(rng.uniform(1.0, 1.35)),
            bowl=float(rng.uniform(0.0, 0.5)),
            wall=float(rng.uniform(0.0022, 0.004)),
            base_thickness=float(rng.uniform(0.004, 0.008)),
            foot=float(rng.uniform(0.0, 0.006)),
        )


def outer_radius(p: Params, z: np.ndarray) -> np.ndarray:
    u = np.clip(np.asarray(z, dtype=float) / p.height, 0.0, 1.0)
    straight = 1.0 + (p.flare - 1.0) * u
    bowed = 1.0 + (p.flare - 1.0) * np.sqrt(u)
    return p.radius * ((1.0 - p.bowl) * straight + p.bowl * bowed)


def profile(p: Params) -> np.ndarray:
    h, w = p.height, p.wall
    foot = p.foot if p.foot >= 0.002 else 0.0
    pts = [(0.0, foot)]
    if foot:
        r0 = float(outer_radius(p, np.array([0.0]))[0])
        pts += [(0.7 * r0, foot), (0.72 * r0, 0.0), (0.86 * r0, 0.0), (0.9 * r0, foot)]
    zs = np.linspace(foot, h - w / 2.0, 16)
    zs[0] = foot + 0.0015
    pts.append((float(outer_radius(p, np.array([foot]))[0]) - 0.0015, foot))
    pts += [(float(r), float(z)) for r, z in zip(outer_radius(p, zs), zs, strict=True)]
    cx = float(outer_radius(p, np.array([h - w / 2.0]))[0]) - w / 2.0
    pts += [(cx + w / 2.0 * np.cos(a), h - w / 2.0 + w / 2.0 * np.sin(a)) for a in np.linspace(0, np.pi, 9)[1:-1]]
    zi = np.linspace(h - w / 2.0, foot + p.base_thickness, 16)
    pts += [(float(r) - w, float(z)) for r, z in zip(outer_radius(p, zi), zi, strict=True)]
    pts.append((0.0, foot + p.base_thickness))
    return np.array(pts)


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    return solids.revolve(profile(p), _SEGMENTS), {"rim_center": np.array([0.0, 0.0, p.height])}
