"""Hand saws lying flat: a long toothed blade along +x, teeth toward -y, and a handle at -x.

The blade is lofted through wedge cross-sections (thicker at the spine than at the teeth) placed at
every tooth's gullet and point, so the teeth are real geometry. Handles are either a closed D-shaped
grip around a finger hole (a panel saw; genus 1) or a straight grip in line with the blade (a
pruning or drywall saw).

Keypoints (canonical frame, blade toward +x, teeth toward -y):
- ``handle_center``: where the hand holds: the middle of the closed grip's rear bar, or the middle of a
  straight handle's length; on the grip's centre line, inside it.
- ``blade_mid``: centre of the blade at mid-length, halfway between spine and teeth, mid-thickness.
- ``blade_edge_mid``: the toothed edge at the blade's mid-length (mid-thickness).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "saw"
HANDLE_STYLES = ("closed", "straight")
TEETH_THICKNESS = 0.0004
#: Allowed values of the string parameters.
CHOICES = {"handle_style": HANDLE_STYLES}


@dataclass(frozen=True)
class Params:
    blade_length: float  #: from the handle to the tip (m)
    heel_width: float  #: blade width (teeth to spine) at the handle (m)
    tip_width: float  #: blade width at the tip (m)
    spine_curve: float  #: bulge (+) or hollow (-) of the spine at mid-length, fraction of the heel width
    tooth_pitch: float  #: distance between teeth (m)
    tooth_depth: float  #: gullet depth (m)
    spine_thickness: float  #: blade thickness at the spine (m)
    handle_style: str  #: one of HANDLE_STYLES
    handle_length: float  #: handle extent along x (m)
    handle_height: float  #: closed grip's extent along y (m)
    handle_angle: float  #: backward lean of the closed grip's rear bar (degrees)
    handle_thickness: float  #: handle thickness along z (m)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            blade_length=float(rng.uniform(0.22, 0.42)),
            heel_width=float(rng.uniform(0.06, 0.11)),
            tip_width=float(rng.uniform(0.025, 0.05)),
            spine_curve=float(rng.uniform(-0.1, 0.1)),
            tooth_pitch=float(rng.uniform(0.003, 0.006)),
            tooth_depth=float(rng.uniform(0.0018, 0.0035)),
            spine_thickness=float(rng.uniform(0.0012, 0.002)),
            handle_style=str(rng.choice(HANDLE_STYLES)),
            handle_length=float(rng.uniform(0.09, 0.13)),
            handle_height=float(rng.uniform(0.09, 0.12)),
            handle_angle=float(rng.uniform(0.0, 20.0)),
            handle_thickness=float(rng.uniform(0.018, 0.026)),
        )


def spine_y(p: Params, x: np.ndarray) -> np.ndarray:
    """Spine line: teeth line at y = -heel_width, so the spine is at 0 at the heel and slopes to the tip."""
    u = np.clip(np.asarray(x, dtype=float) / p.blade_length, 0.0, 1.0)
    width = p.heel_width + (p.tip_width - p.heel_width) * u + p.spine_curve * p.heel_width * np.sin(np.pi * u)
    return -p.heel_width + width


def edge_profile(p: Params, x_start: float) -> tuple[np.ndarray, np.ndarray]:
    """x stations and the edge's y at each: a plain edge under the handle, then gullet/point pairs."""
    teeth_start = 0.012
    xs = [x_start, teeth_start]
    ys = [-p.heel_width + p.tooth_depth, -p.heel_width + p.tooth_depth]
    x = teeth_start
    while x + p.tooth_pitch <= p.blade_length - 0.004:
        xs += [x + 0.7 * p.tooth_pitch, x + p.tooth_pitch]
        ys += [-p.heel_width, -p.heel_width + p.tooth_depth]
        x += p.tooth_pitch
    xs.append(p.blade_length)
    ys.append(-p.heel_width + p.tooth_depth)
    return np.array(xs), np.array(ys)


def blade(p: Params, x_start: float, tang_y: float | None = None) -> tuple[Manifold, np.ndarray, np.ndarray]:
    """The toothed wedge blade from ``x_start``; with ``tang_y`` a narrow tang at that y runs into a handle."""
    xs, ys = edge_profile(p, x_start)
    rings = []
    if tang_y is not None:
        t = p.spine_thickness
        for x in (x_start, -0.0005):
            ring = [(tang_y + 0.008, t / 2), (tang_y, t / 2), (tang_y - 0.008, t / 2),
                    (tang_y - 0.008, -t / 2), (tang_y, -t / 2), (tang_y + 0.008, -t / 2)]
            rings.append(np.array([[x, y, z] for y, z in ring]))
        xs, ys = xs[1:], ys[1:]
        xs = np.concatenate([[0.0], xs])
        ys = np.concatenate([[ys[0]], ys])
    for x, ye in zip(xs, ys, strict=True):
        ys_ = float(spine_y(p, np.array([x]))[0])
        t, te = p.spine_thickness, TEETH_THICKNESS
        yb = ye + 0.3 * (ys_ - ye)
        ring = [(ys_, t / 2), (yb, t / 2), (ye, te / 2), (ye, -te / 2), (yb, -t / 2), (ys_, -t / 2)]
        rings.append(np.array([[x, y, z] for y, z in ring]))
    return solids.loft(rings), xs, ys


def closed_grip(p: Params) -> tuple[Manifold, np.ndarray]:
    """A D-shaped ring around a finger hole, in the xy plane; its front bar holds the blade's heel."""
    bar = 0.011
    bottom = -p.heel_width + 0.006
    top = max(bottom + p.handle_height, 0.006)
    half_x, half_y = p.handle_length / 2.0 - bar, (top - bottom) / 2.0
    xc, yc = -0.004 - half_x, (top + bottom) / 2.0
    ring = solids.superellipse(half_x, half_y, 3.5, 72)
    x = ring[:, 0] + xc
    y = ring[:, 1] + yc
    rear = np.clip((xc + half_x - x) / (2 * half_x), 0.0, 1.0)
    x = x - np.tan(np.radians(p.handle_angle)) * (y - bottom) * rear
    path = np.column_stack([x, y, np.zeros_like(x)])
    z_axis = np.array([0.0, 0.0, 1.0])
    solid = solids.sweep(path, bar, p.handle_thickness / 2.0, sides=16, plane_normal=z_axis, closed=True)
    grip_centre = path[36].copy()  # theta = pi: the middle of the rear bar
    return solid, grip_centre


def straight_grip_y(p: Params) -> float:
    """y of a straight handle's axis: a little below the spine."""
    return -0.018


def straight_grip(p: Params) -> tuple[Manifold, np.ndarray]:
    y_h = straight_grip_y(p)
    width, height = 0.03, p.handle_thickness
    rings = []
    for u in np.linspace(0.0, 1.0, 30):
        x = -p.handle_length + u * (p.handle_length + 0.003)
        d = u * p.handle_length
        end = np.sqrt(max(1.0 - ((0.008 - d) / 0.008) ** 2, 0.0)) if d < 0.008 else 1.0
        scale = (1.0 + 0.12 * np.sin(np.pi * u)) * max(end, 0.2)
        r2 = solids.superellipse(scale * width / 2, scale * height / 2, 2.6, 24)
        rings.append(np.column_stack([np.full(24, x), r2[:, 0] + y_h, r2[:, 1]]))
    return solids.loft(rings), np.array([-p.handle_length / 2.0, y_h, 0.0])


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    if p.handle_style == "closed":
        handle, grip = closed_grip(p)
        x_start = -0.004 - 0.002
    else:
        handle, grip = straight_grip(p)
        x_start = -0.6 * p.handle_length
    tang = None if p.handle_style == "closed" else straight_grip_y(p)
    blade_solid, xs, ys = blade(p, x_start, tang)
    solid = solids.union([blade_solid, handle])
    x_mid = p.blade_length / 2.0
    y_edge = float(np.interp(x_mid, xs, ys))
    y_spine = float(spine_y(p, np.array([x_mid]))[0])
    keypoints = {
        "handle_center": grip,
        "blade_mid": np.array([x_mid, (y_edge + y_spine) / 2.0, 0.0]),
        "blade_edge_mid": np.array([x_mid, y_edge, 0.0]),
    }
    return solid, keypoints
