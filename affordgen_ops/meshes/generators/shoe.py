"""Shoes: a foot-shaped upper with a cavity open at the collar, a sole that follows the foot bed, and a
heel block; left and right shoes are mirror images (``side``).

The upper is a lofted "last" (asymmetric sections: the medial side straighter with the arch, the toe
shifted toward the big toe) cut at the collar line and hollowed by a smaller inner last, so the foot
opening is real. A right shoe has its medial side (big toe) at +y; a left shoe at -y.

Keypoints (canonical frame, +x toward the toe):
- ``heel_grip``: the top of the heel counter: the collar's rim at the back of the heel, mid-wall, y at
  the heel's centre line (on the rim surface).
- ``sole_center``: the centre of the sole's underside: the point of the bottom surface below the
  middle of the shoe's length on its centre line (raised off the ground under the arch of a heel).
- ``toe_tip``: the front of the toe: the foremost surface point at the toe's centre line and mid
  toe-box height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold
from scipy.interpolate import PchipInterpolator

from affordgen_ops.meshes.generators import solids

CATEGORY = "shoe"
SIDES = ("left", "right")
#: Allowed values of the string parameters.
CHOICES = {"side": SIDES}
_RING = 32

_WIDTH_U = np.array([0.0, 0.05, 0.12, 0.22, 0.36, 0.5, 0.62, 0.7, 0.8, 0.9, 1.0])
_WIDTH_W = np.array([0.58, 0.62, 0.66, 0.65, 0.6, 0.66, 0.86, 0.95, 0.93, 0.82, 0.7])


@dataclass(frozen=True)
class Params:
    length: float  #: heel to toe (m)
    width: float  #: width at the ball of the foot (m)
    heel_height: float  #: height of the heel block under the heel (m)
    heel_taper: float  #: how much the heel narrows toward the ground, fraction (stiletto-like near 0.6)
    sole_thickness: float  #: (m)
    collar_height: float  #: height of the collar above the insole at the heel (m)
    toe_height: float  #: height of the toe box above the insole (m)
    toe_shape: float  #: plan-view toe exponent (1.6 pointed, 2 round, 3 square)
    toe_spring: float  #: lift of the toe off the ground (m)
    opening_length: float  #: where the opening ends (the throat), fraction of the length
    wall: float  #: thickness of the upper (m)
    side: str  #: "left" or "right"

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            length=float(rng.uniform(0.22, 0.30)),
            width=float(rng.uniform(0.075, 0.105)),
            heel_height=float(rng.uniform(0.008, 0.065)),
            heel_taper=float(rng.uniform(0.0, 0.55)),
            sole_thickness=float(rng.uniform(0.008, 0.02)),
            collar_height=float(rng.uniform(0.04, 0.085)),
            toe_height=float(rng.uniform(0.028, 0.045)),
            toe_shape=float(rng.uniform(1.6, 3.0)),
            toe_spring=float(rng.uniform(0.0, 0.012)),
            opening_length=float(rng.uniform(0.42, 0.58)),
            wall=float(rng.uniform(0.003, 0.005)),
            side=str(rng.choice(SIDES)),
        )


class _Outline:
    """The shoe's plan outline and heights as functions of u = x / length (right shoe)."""

    def __init__(self, p: Params) -> None:
        self.p = p
        self._width = PchipInterpolator(_WIDTH_U, _WIDTH_W)
        u_o = p.opening_length
        instep = max(0.052, 0.9 * p.collar_height)
        self._last = PchipInterpolator(
            [0.0, 0.25, u_o, 0.76, 0.9, 1.0],
            [p.collar_height + 0.022, p.collar_height + 0.02, instep + 0.004, 1.2 * p.toe_height, p.toe_height,
             0.75 * p.toe_height],
        )

    def half_width(self, u: np.ndarray) -> np.ndarray:
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        w = self._width(u) * self.p.width / 2.0
        heel = np.sqrt(np.clip(1.0 - (1.0 - np.minimum(u, 0.1) / 0.1) ** 2, 0.0, 1.0))
        s = np.clip((u - 0.78) / 0.22, 0.0, 1.0)
        toe = np.clip(1.0 - s**self.p.toe_shape, 0.0, 1.0) ** (1.0 / self.p.toe_shape)
        return np.maximum(w * heel * toe, 0.0008)

    def medial_scale(self, u: np.ndarray) -> np.ndarray:
        """The arch: the medial side pulls in under the middle of the foot."""
        return 1.0 - 0.16 * np.exp(-(((np.asarray(u) - 0.42) / 0.12) ** 2))

    def centre_y(self, u: np.ndarray) -> np.ndarray:
        """The toe's point sits toward the big toe (+y on a right shoe)."""
        return 0.1 * self.p.width / 2.0 * solids.smoothstep(0.55, 1.0, u)

    def bottom_z(self, u: np.ndarray) -> np.ndarray:
        """Underside of the sole: raised by the heel at the back, by the toe spring at the front."""
        u = np.asarray(u, dtype=float)
        heel = self.p.heel_height * (1.0 - solids.smoothstep(0.2, 0.62, u))
        return heel + self.p.toe_spring * solids.smoothstep(0.82, 1.0, u) ** 2

    def last_top(self, u: np.ndarray) -> np.ndarray:
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        return self.bottom_z(u) + self.p.sole_thickness + self._last(u)

    def collar_z(self, u: np.ndarray) -> np.ndarray:
        """The collar line the opening is cut at (rising steeply to the throat)."""
        u = np.asarray(u, dtype=float)
        p = self.p
        dip = 1.0 - 0.12 * np.sin(np.pi * np.clip(u / p.opening_length, 0.0, 1.0))
        line = self.bottom_z(np.zeros_like(u)) + p.sole_thickness + p.collar_height * dip
        ramp = solids.smoothstep(p.opening_length - 0.07, p.opening_length, u)
        return line + ramp * 0.15


def _ring(y_c: float, w_med: float, w_lat: float, z_lo: float, z_hi: float, count: int = _RING) -> np.ndarray:
    """An asymmetric section in (y, z): flat-ish bottom, rounded top; medial half toward +y."""
    theta = np.linspace(0.0, 2 * np.pi, count, endpoint=False) - np.pi / 2
    c, s = np.cos(theta), np.sin(theta)
    n = np.where(s > 0, 2.4, 5.0)
    z_mid = z_lo + 0.4 * (z_hi - z_lo)
    half_z = np.where(s > 0, z_hi - z_mid, z_mid - z_lo)
    half_y = np.where(c > 0, w_med, w_lat)
    y = y_c + half_y * np.sign(c) * np.abs(c) ** (2.0 / n)
    z = z_mid + half_z * np.sign(s) * np.abs(s) ** (2.0 / n)
    return np.column_stack([y, z])


def _loft_along_x(xs: np.ndarray, rings_yz: list[np.ndarray]) -> Manifold:
    return solids.loft([np.column_stack([np.full(len(r), x), r]) for x, r in zip(xs, rings_yz, strict=True)])


def _stations(count: int) -> np.ndarray:
    """u samples, denser at the rounded heel and toe."""
    t = np.linspace(0.0, 1.0, count)
    return 0.5 - 0.5 * np.cos(np.pi * t)


def build_right(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    o = _Outline(p)
    length, wall = p.length, p.wall
    us = _stations(44)

    def section(u: float, z_lo: float, z_hi: float, shrink: float = 1.0) -> np.ndarray:
        w = float(o.half_width(u))
        return _ring(float(o.centre_y(u)), shrink * w * float(o.medial_scale(u)), shrink * w, z_lo, z_hi)

    last = _loft_along_x(us * length, [
        section(u, float(o.bottom_z(u)) + 0.5 * p.sole_thickness, float(o.last_top(u))) for u in us
    ])
    lip = 0.003
    sole_rings = []
    for u in us:
        w = float(o.half_width(u)) + lip * float(np.sqrt(np.clip(1.0 - (2 * u - 1) ** 8, 0.0, 1.0)))
        z0 = float(o.bottom_z(u))
        ring = solids.superellipse(1.0, 1.0, 6.0, 20)
        y = float(o.centre_y(u)) + np.where(ring[:, 0] > 0, w * float(o.medial_scale(u)), w) * ring[:, 0]
        z = z0 + p.sole_thickness * (0.5 + 0.5 * ring[:, 1])
        sole_rings.append(np.column_stack([y, z]))
    sole = _loft_along_x(us * length, sole_rings)

    # Heel block: the back of the outline, narrowing toward the ground by heel_taper.
    u_hb = 0.24
    hu = np.linspace(0.0, u_hb, 12)
    lat = np.column_stack([hu * length, o.centre_y(hu) - o.half_width(hu)])
    med = np.column_stack([hu * length, o.centre_y(hu) + o.half_width(hu) * o.medial_scale(hu)])
    outline = np.concatenate([lat, med[::-1]])
    centre = np.array([0.45 * u_hb * length, 0.0])
    top_z = p.heel_height + 0.5 * p.sole_thickness
    heel_rings = []
    for z in np.linspace(0.0, top_z, 5):
        shrink = 1.0 - p.heel_taper * (1.0 - z / top_z) ** 1.5
        xy = centre + (outline - centre) * shrink
        heel_rings.append(np.column_stack([xy, np.full(len(xy), z)]))
    heel = solids.loft(heel_rings)

    cutter_u = np.concatenate([np.linspace(-0.05, p.opening_length - 0.08, 8), np.linspace(p.opening_length - 0.07,
                                                                                        p.opening_length + 0.01, 10)])
    cutter_rings = []
    for u in cutter_u:
        z0 = float(o.collar_z(np.array(max(u, 0.0))))
        cutter_rings.append(np.array([[-p.width, z0], [p.width, z0], [p.width, z0 + 0.4], [-p.width, z0 + 0.4]]))
    cutter = _loft_along_x(cutter_u * length, cutter_rings)

    inner_len = length - 2.5 * wall
    inner_rings, inner_x = [], []
    for s in _stations(36):
        x = wall + s * inner_len
        u = x / length
        z_lo = float(o.bottom_z(u)) + p.sole_thickness
        z_hi = float(o.last_top(u)) - wall
        shrink = (p.width / 2.0 - wall) / (p.width / 2.0)
        w = float(o.half_width(s))
        inner_rings.append(_ring(float(o.centre_y(s)), shrink * w * float(o.medial_scale(s)), shrink * w, z_lo, z_hi))
        inner_x.append(x)
    cavity = _loft_along_x(np.array(inner_x), inner_rings)

    solid = solids.subtract(solids.union([last, sole, heel]), [cutter, cavity])

    x_back = wall / 2.0
    heel_grip = solids.first_hit(solid, (x_back, float(o.centre_y(0.0)), 2.0), (0.0, 0.0, -1.0))
    sole_center = solids.first_hit(solid, (length / 2.0, float(o.centre_y(0.5)), -1.0), (0.0, 0.0, 1.0))
    toe_z = float(o.bottom_z(1.0)) + p.sole_thickness + 0.4 * p.toe_height
    toe_tip = solids.first_hit(solid, (2.0, float(o.centre_y(1.0)), toe_z), (-1.0, 0.0, 0.0))
    return solid, {"heel_grip": heel_grip, "sole_center": sole_center, "toe_tip": toe_tip}


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    solid, keypoints = build_right(p)
    if p.side == "left":
        solid = solid.mirror((0.0, 1.0, 0.0))
        keypoints = {k: v * np.array([1.0, -1.0, 1.0]) for k, v in keypoints.items()}
    return solid, keypoints
