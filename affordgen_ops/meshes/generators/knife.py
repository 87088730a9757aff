"""Knives lying flat: a wedge-section blade along +x with its cutting edge toward -y, and a thicker
rounded handle along -x.

The blade is lofted through cross-sections that are thick at the spine and thin (0.3 mm) at the edge,
so the edge side is recognisable from geometry alone; the handle is several times thicker than the
blade. Spine drop, edge belly and grind line vary the blade from a chef's knife to a paring knife.

Keypoints (canonical frame, blade toward +x, edge toward -y):
- ``handle_center``: centre of the handle's cross-section at the middle of its length (inside it).
- ``blade_mid``: centre of the blade at mid-length, halfway between spine and edge, mid-thickness.
- ``blade_edge_mid``: the cutting edge at the blade's mid-length (mid-thickness).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "knife"
EDGE_THICKNESS = 0.0003
CHOICES: dict[str, tuple[str, ...]] = {}


@dataclass(frozen=True)
class Params:
    blade_length: float  #: from the heel to the tip (m)
    blade_width: float  #: spine to edge at the heel (m)
    blade_curvature: float  #: 0 a straight edge rising only at the tip, 1 a strongly curved belly
    tip_drop: float  #: how far the spine drops toward the edge at the tip, fraction of the width
    grind: float  #: fraction of the width that is bevelled (1 a full flat grind, 0.35 a saber grind)
    spine_thickness: float  #: blade thickness at the spine, at the heel (m)
    handle_length: float  #: (m)
    handle_height: float  #: handle thickness along z, lying flat (m)
    handle_width: float  #: handle width along y (m)
    handle_swell: float  #: bulge of the handle at its middle, fraction
    handle_offset: float  #: how far the handle sits below the spine line, fraction of its half-width
    bolster_length: float  #: length of the bolster between handle and blade (m); under 4 mm none

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            blade_length=float(rng.uniform(0.09, 0.19)),
            blade_width=float(rng.uniform(0.018, 0.045)),
            blade_curvature=float(rng.uniform(0.0, 1.0)),
            tip_drop=float(rng.uniform(0.0, 0.6)),
            grind=float(rng.uniform(0.35, 0.95)),
            spine_thickness=float(rng.uniform(0.0016, 0.003)),
            handle_length=float(rng.uniform(0.085, 0.125)),
            handle_height=float(rng.uniform(0.013, 0.02)),
            handle_width=float(rng.uniform(0.016, 0.026)),
            handle_swell=float(rng.uniform(0.0, 0.2)),
            handle_offset=float(rng.uniform(0.0, 0.8)),
            bolster_length=float(rng.uniform(0.0, 0.015)),
        )


def spine_y(p: Params, u: np.ndarray) -> np.ndarray:
    """Spine line (y) along the blade, u = x / blade_length; 0 at the heel."""
    start = 0.55
    t = np.clip((np.asarray(u) - start) / (1.0 - start), 0.0, 1.0)
    return -p.tip_drop * p.blade_width * t**2


def edge_y(p: Params, u: np.ndarray) -> np.ndarray:
    """Cutting-edge line (y) along the blade: -width at the heel, meeting the spine at the tip."""
    k = 6.0 - 4.5 * p.blade_curvature
    w = p.blade_width
    u = np.asarray(u, dtype=float)
    heel = 0.2 * w * np.clip(1.0 - u / 0.06, 0.0, 1.0) ** 2  # a rounded heel, not a square corner
    return -w + heel + (w - p.tip_drop * w) * u**k


def blade_sections(p: Params, handle_y: float) -> list[np.ndarray]:
    """Wedge cross-sections (y, z rings at x) from the tang inside the handle to the tip."""
    sections = []
    tang_half = 0.25 * p.handle_width
    t0 = p.spine_thickness
    for x in (-0.7 * p.handle_length, -0.0005):
        ys = np.array([handle_y + tang_half, handle_y, handle_y - tang_half])
        ring = [(ys[0], t0 / 2), (ys[1], t0 / 2), (ys[2], t0 / 2), (ys[2], -t0 / 2), (ys[1], -t0 / 2), (ys[0], -t0 / 2)]
        sections.append(np.array([[x, y, z] for y, z in ring]))
    us = np.sin(np.linspace(0.0, 1.0, 40) * np.pi / 2)
    for u in us:
        x = u * p.blade_length
        ys, ye = float(spine_y(p, u)), float(edge_y(p, u))
        t = t0 * (1.0 - 0.7 * u)
        if u >= 1.0:
            ys, ye, t = ys + 0.0003, ys - 0.0003, EDGE_THICKNESS
        yb = ye + p.grind * (ys - ye)
        te = min(EDGE_THICKNESS, t)
        ring = [(ys, t / 2), (yb, t / 2), (ye, te / 2), (ye, -te / 2), (yb, -t / 2), (ys, -t / 2)]
        sections.append(np.array([[x, y, z] for y, z in ring]))
    return sections


def handle_sections(p: Params, handle_y: float, front: float) -> list[np.ndarray]:
    """Superelliptic rings from the rounded butt (-handle_length) to ``front``."""
    length = p.handle_length + front
    butt = 0.006
    rings = []
    for u in np.linspace(0.0, 1.0, 36):
        x = -p.handle_length + u * length
        d = u * length
        end = np.sqrt(max(1.0 - ((butt - d) / butt) ** 2, 0.0)) if d < butt else 1.0
        scale = (1.0 + p.handle_swell * np.sin(np.pi * u)) * max(end, 0.2)
        ring2 = solids.superellipse(scale * p.handle_width / 2, scale * p.handle_height / 2, 2.6, 24)
        rings.append(np.column_stack([np.full(24, x), ring2[:, 0] + handle_y, ring2[:, 1]]))
    return rings


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    handle_y = -(p.handle_width / 2) * (1.0 + p.handle_offset)
    parts = [solids.loft(blade_sections(p, handle_y)), solids.loft(handle_sections(p, handle_y, 0.002))]
    if p.bolster_length >= 0.004:
        top = handle_y + 0.52 * p.handle_width
        bottom = max(-p.blade_width + 0.002, handle_y - 0.75 * p.handle_width)
        rings = []
        for x, zs in ((-0.004, 0.48), (p.bolster_length * 0.7, 0.42), (p.bolster_length, 0.3)):
            ring2 = solids.superellipse((top - bottom) / 2, zs * p.handle_height, 3.0, 24)
            rings.append(np.column_stack([np.full(24, x), ring2[:, 0] + (top + bottom) / 2, ring2[:, 1]]))
        parts.append(solids.loft(rings))
    solid = solids.union(parts)
    u = 0.5
    x_mid = u * p.blade_length
    keypoints = {
        "handle_center": np.array([-p.handle_length / 2, handle_y, 0.0]),
        "blade_mid": np.array([x_mid, float(spine_y(p, u) + edge_y(p, u)) / 2, 0.0]),
        "blade_edge_mid": np.array([x_mid, float(edge_y(p, u)), 0.0]),
    }
    return solid, keypoints
