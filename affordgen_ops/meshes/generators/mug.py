"""Mugs: a revolved body with a closed flat base and a cavity open at the top, and a loop handle at +x.

The handle is a tube whose ends are buried in the wall (never reaching the cavity), so the mug is one
watertight genus-1 body: the hole between handle and body stays open for a rack prong.

Keypoints (canonical frame, +x toward the handle):
- ``handle_grip``: the outermost point of the handle's outer surface at the handle's mid-height (y = 0).
- ``handle_hole``: centre of the opening between handle and body, at the handle's mid-height: halfway
  between the body's outer wall and the handle's inner surface (in the air, where a prong goes).
- ``pour_lip``: the top of the rim opposite the handle (-x), midway across the wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "mug"
_SEGMENTS = 48
#: Allowed values of the string parameters.
CHOICES = {"handle_style": solids.HANDLE_STYLES}


@dataclass(frozen=True)
class Params:
    radius: float  #: outer radius at the base (m)
    height: float  #: body height (m)
    taper: float  #: top radius / base radius
    belly: float  #: outward bulge of the wall at mid-height, as a fraction of the radius
    wall: float  #: wall thickness (m)
    base_thickness: float  #: thickness of the closed base (m)
    handle_style: str  #: one of solids.HANDLE_STYLES
    handle_span: float  #: vertical distance between the handle's attachments, fraction of the height
    handle_center: float  #: height of the handle's middle, fraction of the height
    handle_reach: float  #: distance from the wall to the handle's centre line at mid-height (m)
    handle_thickness: float  #: half-thickness of the handle bar in the handle's plane (m)
    handle_width: float  #: half-width of the handle bar across it, along y (m)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            radius=float(rng.uniform(0.032, 0.045)),
            height=float(rng.uniform(0.07, 0.11)),
            taper=float(rng.uniform(0.85, 1.15)),
            belly=float(rng.uniform(-0.06, 0.12)),
            wall=float(rng.uniform(0.003, 0.0055)),
            base_thickness=float(rng.uniform(0.006, 0.012)),
            handle_style=str(rng.choice(solids.HANDLE_STYLES)),
            handle_span=float(rng.uniform(0.45, 0.75)),
            handle_center=float(rng.uniform(0.44, 0.56)),
            handle_reach=float(rng.uniform(0.024, 0.040)),
            handle_thickness=float(rng.uniform(0.004, 0.0065)),
            handle_width=float(rng.uniform(0.0045, 0.009)),
        )


def outer_radius(p: Params, z: np.ndarray) -> np.ndarray:
    """The body's outer radius at height z."""
    z = np.asarray(z, dtype=float)
    u = np.clip(z / p.height, 0.0, 1.0)
    return p.radius * (1.0 + (p.taper - 1.0) * u + p.belly * np.sin(np.pi * u))


def body_profile(p: Params) -> np.ndarray:
    """Closed (r, z) outline of the body: flat base, wall, rounded rim, cavity down to the base."""
    h, w = p.height, p.wall
    chamfer = 0.002
    z_rim = h - w / 2.0
    zs = np.linspace(chamfer, z_rim, 16)
    outer = np.stack([outer_radius(p, zs), zs], axis=1)
    cx = float(outer_radius(p, np.array([z_rim]))[0]) - w / 2.0
    phi = np.linspace(0.0, np.pi, 9)[1:-1]
    rim = np.stack([cx + w / 2.0 * np.cos(phi), z_rim + w / 2.0 * np.sin(phi)], axis=1)
    fillet = min(0.004, (h - p.base_thickness) * 0.2)
    zi = np.linspace(z_rim, p.base_thickness + fillet, 14)
    inner = np.stack([outer_radius(p, zi) - w, zi], axis=1)
    r_in = float(outer_radius(p, np.array([p.base_thickness + fillet]))[0]) - w
    psi = np.linspace(0.0, -np.pi / 2.0, 6)[1:]
    corner = np.stack([r_in - fillet + fillet * np.cos(psi), p.base_thickness + fillet + fillet * np.sin(psi)], axis=1)
    return np.concatenate(
        [[[0.0, 0.0], [outer_radius(p, np.array([0.0]))[0] - chamfer, 0.0]], outer, rim, inner, corner,
         [[0.0, p.base_thickness]]]
    )


def handle_heights(p: Params) -> tuple[float, float]:
    """(top, bottom) attachment heights, kept inside the wall's solid height."""
    margin = max(p.handle_thickness, p.handle_width) + 0.004
    half = p.handle_span * p.height / 2.0
    centre = p.handle_center * p.height
    top = min(centre + half, p.height - margin)
    bottom = max(centre - half, margin)
    return top, bottom


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    body = solids.revolve(body_profile(p), _SEGMENTS)
    z_top, z_bottom = handle_heights(p)
    path = solids.side_handle_path(
        lambda z: outer_radius(p, z), z_top, z_bottom, p.handle_reach, p.handle_style, inset=0.7 * p.wall
    )
    # The bar must stay inside the wall across its width too (the wall curves away at |y| > 0).
    width = min(p.handle_width, 0.3 * p.radius)
    handle = solids.sweep(path, p.handle_thickness, width, sides=16, plane_normal=np.array([0.0, 1.0, 0.0]))
    solid = solids.union([body, handle])
    z_mid = (z_top + z_bottom) / 2.0
    hits = solids.ray_hits(solid, (1.0, 0.0, z_mid), (-1.0, 0.0, 0.0))
    if len(hits) < 3:
        raise solids.SolidError("mug handle not found by the keypoint ray")
    r_lip = float(outer_radius(p, np.array([p.height - p.wall / 2.0]))[0]) - p.wall / 2.0
    keypoints = {
        "handle_grip": hits[0],
        "handle_hole": (hits[1] + hits[2]) / 2.0,
        "pour_lip": np.array([-r_lip, 0.0, p.height]),
    }
    return solid, keypoints
