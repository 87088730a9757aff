"""Handbags: a rounded box-like body lofted along z (flat bottom, tapered, pinched at the top) and one
arched handle across the width (x), so the bag hangs from a prong by its handle (genus 1).

Keypoints (canonical frame, +x across the width, handle up):
- ``handle_grip``: the top of the handle (the highest point of its surface, at x = y = 0).
- ``handle_hole``: centre of the opening under the handle: halfway between the handle's underside and
  the top of the body at x = y = 0 (in the air).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "handbag"
HANDLE_STYLES = ("round", "trapezoid")
HANDLE_PROFILES = ("round", "strap")
#: Allowed values of the string parameters.
CHOICES = {"handle_style": HANDLE_STYLES, "handle_profile": HANDLE_PROFILES}


@dataclass(frozen=True)
class Params:
    width: float  #: body extent along x (m)
    height: float  #: body height (m)
    depth: float  #: body extent along y at the bottom (m)
    taper: float  #: bottom wider (+) or narrower (-) than the top, fraction of the width
    pinch: float  #: how much the depth narrows toward the top, fraction
    boxiness: float  #: superellipse exponent of the horizontal section (2 oval, 5 box)
    top_round: float  #: radius of the rounded top edge (m)
    handle_style: str  #: one of HANDLE_STYLES
    handle_span: float  #: distance between the handle's feet, fraction of the top width
    handle_height: float  #: height of the handle above the body (m)
    handle_thickness: float  #: half-thickness of the handle (m)
    handle_profile: str  #: one of HANDLE_PROFILES (a round cord or a flat strap)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            width=float(rng.uniform(0.22, 0.38)),
            height=float(rng.uniform(0.14, 0.26)),
            depth=float(rng.uniform(0.08, 0.15)),
            taper=float(rng.uniform(-0.1, 0.3)),
            pinch=float(rng.uniform(0.0, 0.45)),
            boxiness=float(rng.uniform(2.2, 5.0)),
            top_round=float(rng.uniform(0.008, 0.03)),
            handle_style=str(rng.choice(HANDLE_STYLES)),
            handle_span=float(rng.uniform(0.35, 0.7)),
            handle_height=float(rng.uniform(0.06, 0.13)),
            handle_thickness=float(rng.uniform(0.005, 0.009)),
            handle_profile=str(rng.choice(HANDLE_PROFILES)),
        )


def half_sizes(p: Params, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-width (x) and half-depth (y) of the body at height z, before edge rounding."""
    u = np.asarray(z, dtype=float) / p.height
    a = p.width / 2.0 * (1.0 + p.taper * (0.5 - u)) / (1.0 + 0.5 * abs(p.taper))
    b = p.depth / 2.0 * (1.0 - p.pinch * u**2)
    return a, b


def _rounding(z: np.ndarray, radius: float) -> np.ndarray:
    """How far a rounded edge of ``radius`` pulls the section in at distance z from the face."""
    z = np.clip(z, 0.0, radius)
    return radius - np.sqrt(np.maximum(radius**2 - (radius - z) ** 2, 0.0))


def body(p: Params) -> Manifold:
    bottom_r = 0.012
    top_r = min(p.top_round, 0.45 * p.depth * (1.0 - p.pinch))
    zs = np.unique(np.concatenate([
        bottom_r * (1 - np.cos(np.linspace(0, np.pi / 2, 7))),
        np.linspace(bottom_r, p.height - top_r, 10),
        p.height - top_r + top_r * np.sin(np.linspace(0, np.pi / 2, 9)),
    ]))
    rings = []
    for z in zs:
        a, b = half_sizes(p, z)
        pull = float(_rounding(np.array(z), bottom_r) + _rounding(np.array(p.height - z), top_r))
        ring = solids.superellipse(max(a - pull, 0.004), max(b - pull, 0.002), p.boxiness, 56)
        rings.append(np.column_stack([ring, np.full(len(ring), z)]))
    return solids.loft(rings)


def handle_path(p: Params) -> np.ndarray:
    a_top, _ = half_sizes(p, p.height)
    half_span = p.handle_span * (float(a_top) - p.top_round)
    base = p.height - 0.012
    rise = p.handle_height + 0.012
    phi = np.linspace(np.pi, 0.0, 48)
    c, s = np.cos(phi), np.sin(phi)
    if p.handle_style == "trapezoid":
        c, s = np.sign(c) * np.abs(c) ** 0.6, np.abs(s) ** 0.4
    return np.column_stack([half_span * c, np.zeros_like(c), base + rise * s])


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    if p.handle_profile == "strap":
        in_plane, across = 0.6 * p.handle_thickness, 2.0 * p.handle_thickness
    else:
        in_plane, across = p.handle_thickness, p.handle_thickness
    handle = solids.sweep(handle_path(p), in_plane, across, sides=16, plane_normal=np.array([0.0, 1.0, 0.0]))
    solid = solids.union([body(p), handle])
    hits = solids.ray_hits(solid, (0.0, 0.0, 2.0), (0.0, 0.0, -1.0))
    if len(hits) < 3:
        raise solids.SolidError("handbag handle not found by the keypoint ray")
    return solid, {"handle_grip": hits[0], "handle_hole": (hits[1] + hits[2]) / 2.0}
