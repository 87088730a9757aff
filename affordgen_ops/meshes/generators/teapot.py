"""Teapots: a solid revolved body with a flat base, a lid with a knob on top, a hollow spout at +x and a
loop handle at -x.

The body is closed (the lid is part of the revolved profile, marked by a flange), so the teapot is one
watertight body whose only hole is the handle's (genus 1); the spout is a tube with a blind bore that
opens at its tip.

Keypoints (canonical frame, +x toward the spout):
- ``handle_grip``: the handle's outermost surface point from the body (along -x) at the handle's
  mid-height, y = 0.
- ``spout_tip``: centre of the spout's opening (the end of the spout's centre line).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from manifold3d import Manifold

from affordgen_ops.meshes.generators import solids

CATEGORY = "teapot"
_SEGMENTS = 40
KNOB_STYLES = ("ball", "cylinder", "mushroom")
#: Allowed values of the string parameters.
CHOICES = {"knob_style": KNOB_STYLES, "handle_style": solids.HANDLE_STYLES}


@dataclass(frozen=True)
class Params:
    body_radius: float  #: largest radius of the body (m)
    body_height: float  #: height of the body up to the lid (m)
    belly_height: float  #: height of the widest point, fraction of the body height
    base_fraction: float  #: base radius / body radius
    top_fraction: float  #: lid radius / body radius
    lid_height: float  #: height of the lid's dome (m)
    knob_style: str  #: one of KNOB_STYLES
    knob_size: float  #: knob radius (m)
    spout_length: float  #: straight distance from the body's surface to the tip (m)
    spout_angle: float  #: elevation of the spout above horizontal (degrees)
    spout_curve: float  #: tilt of the tip's direction beyond (+) or below (-) the spout angle
    spout_height: float  #: height where the spout leaves the body, fraction of the body height
    spout_base_radius: float  #: spout radius at the body (m)
    spout_tip_radius: float  #: spout radius at the tip (m)
    handle_style: str  #: one of solids.HANDLE_STYLES
    handle_span: float  #: vertical distance between the handle's attachments, fraction of the body height
    handle_reach: float  #: distance from the body to the handle's centre line at mid-height (m)
    handle_thickness: float  #: half-thickness of the handle bar in its plane (m)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Params:
        return cls(
            body_radius=float(rng.uniform(0.05, 0.075)),
            body_height=float(rng.uniform(0.075, 0.12)),
            belly_height=float(rng.uniform(0.3, 0.6)),
            base_fraction=float(rng.uniform(0.55, 0.85)),
            top_fraction=float(rng.uniform(0.4, 0.65)),
            lid_height=float(rng.uniform(0.008, 0.025)),
            knob_style=str(rng.choice(KNOB_STYLES)),
            knob_size=float(rng.uniform(0.007, 0.012)),
            spout_length=float(rng.uniform(0.06, 0.105)),
            spout_angle=float(rng.uniform(35.0, 62.0)),
            spout_curve=float(rng.uniform(-0.15, 0.3)),
            spout_height=float(rng.uniform(0.2, 0.45)),
            spout_base_radius=float(rng.uniform(0.011, 0.018)),
            spout_tip_radius=float(rng.uniform(0.005, 0.008)),
            handle_style=str(rng.choice(solids.HANDLE_STYLES)),
            handle_span=float(rng.uniform(0.45, 0.7)),
            handle_reach=float(rng.uniform(0.03, 0.05)),
            handle_thickness=float(rng.uniform(0.005, 0.0075)),
        )


def body_radius_at(p: Params, z: np.ndarray) -> np.ndarray:
    """Outer radius of the pot (below the lid) at height z: a smooth belly between base and lid."""
    z = np.clip(np.asarray(z, dtype=float), 0.0, p.body_height)
    r, h = p.body_radius, p.body_height
    zb = p.belly_height * h
    lower = r - (r - p.base_fraction * r) * (1.0 - z / zb) ** 2
    upper = r - (r - p.top_fraction * r) * ((z - zb) / (h - zb)) ** 2
    return np.where(z < zb, lower, upper)


def _knob(p: Params, z0: float, neck: float) -> list[tuple[float, float]]:
    k = p.knob_size
    if p.knob_style == "ball":
        zc = z0 + 0.003 + np.sqrt(k * k - neck * neck)
        theta = np.linspace(-np.arccos(neck / k), np.pi / 2, 10)
        return [(neck, z0 + 0.003)] + [(k * np.cos(t), zc + k * np.sin(t)) for t in theta[:-1]] + [(0.0, zc + k)]
    if p.knob_style == "cylinder":
        top = z0 + 1.4 * k
        return [(neck, z0 + 0.002), (0.8 * k, z0 + 0.004), (0.8 * k, top - 0.002), (0.7 * k, top), (0.0, top)]
    top = z0 + 0.008 + 0.5 * k
    return [(neck, z0 + 0.008), (1.3 * k, z0 + 0.009), (1.3 * k, z0 + 0.0105), (1.0 * k, top), (0.0, top + 0.001)]


def body_profile(p: Params) -> np.ndarray:
    """Closed (r, z) outline: flat base, belly, shoulder, lid flange, dome, knob."""
    h = p.body_height
    chamfer = 0.003
    zs = np.linspace(chamfer, h, 22)
    pts: list[tuple[float, float]] = [(0.0, 0.0), (float(body_radius_at(p, np.array([0.0]))[0]) - chamfer, 0.0)]
    pts += [(float(r), float(z)) for r, z in zip(body_radius_at(p, zs), zs, strict=True)]
    rt = p.top_fraction * p.body_radius
    pts += [(rt + 0.003, h + 0.0005), (rt + 0.003, h + 0.004), (rt, h + 0.005)]
    neck = 0.45 * p.knob_size
    t = np.linspace(0.0, 1.0, 10)[1:]
    z_lid = h + 0.005
    pts += [(neck + (rt - neck) * np.cos(a * np.pi / 2), z_lid + p.lid_height * np.sin(a * np.pi / 2)) for a in t]
    pts += _knob(p, z_lid + p.lid_height, neck)
    return np.array(pts)


def spout_path(p: Params) -> tuple[np.ndarray, np.ndarray, int]:
    """Centre line of the spout from inside the body to the tip, its radii, and the index where it exits.

    The spout leaves the body horizontally (the part inside the body runs straight in, so the tube has
    no kink) and bends up to the tip, which lies ``spout_length`` away at ``spout_angle``; ``spout_curve``
    tilts the tip's direction beyond (+) or below (-) that angle.
    """
    z_s = max(p.spout_height * p.body_height, p.spout_base_radius + 0.006)
    r_s = float(body_radius_at(p, np.array([z_s]))[0])
    # Start a little inside the wall: a section ring lying on the body's surface leaves slivers.
    start = np.array([r_s - 0.004, 0.0, z_s])
    alpha = np.radians(p.spout_angle)
    tip = start + p.spout_length * np.array([np.cos(alpha), 0.0, np.sin(alpha)])
    beta = min(alpha + np.radians(60.0) * p.spout_curve, np.radians(80.0))
    d_start = np.array([1.0, 0.0, 0.0])
    d_tip = np.array([np.cos(beta), 0.0, np.sin(beta)])
    c1 = start + 0.35 * p.spout_length * d_start
    c2 = tip - 0.3 * p.spout_length * d_tip
    t = np.linspace(0.0, 1.0, 28)[:, None]
    curve = (1 - t) ** 3 * start + 3 * (1 - t) ** 2 * t * c1 + 3 * (1 - t) * t**2 * c2 + t**3 * tip
    inside = np.array([start - 0.5 * r_s * d_start, start - 0.25 * r_s * d_start])
    path = np.concatenate([inside, curve])
    tt = np.concatenate([[0.0, 0.0], t[:, 0]])
    radii = p.spout_base_radius + (p.spout_tip_radius - p.spout_base_radius) * tt
    return path, radii, len(inside)


def build(p: Params) -> tuple[Manifold, dict[str, np.ndarray]]:
    body = solids.revolve(body_profile(p), _SEGMENTS)
    y_axis = np.array([0.0, 1.0, 0.0])
    path, radii, exit_index = spout_path(p)
    spout = solids.sweep(path, radii, sides=20, plane_normal=y_axis)
    curve = path[exit_index:]
    tangent = (curve[-1] - curve[-2]) / np.linalg.norm(curve[-1] - curve[-2])
    d0 = (curve[1] - curve[0]) / np.linalg.norm(curve[1] - curve[0])
    bore_path = np.concatenate([[curve[0] - 0.006 * d0], curve, [curve[-1] + 0.01 * tangent]])
    wall = min(0.002, 0.3 * p.spout_tip_radius)
    bore_radii = np.concatenate([[radii[exit_index]], radii[exit_index:], [radii[-1]]]) - wall
    bore = solids.sweep(bore_path, bore_radii, sides=20, plane_normal=y_axis)

    h = p.body_height
    margin = p.handle_thickness + 0.006
    z_top = min(0.5 * h + p.handle_span * h / 2.0, h - margin)
    z_bottom = max(0.5 * h - p.handle_span * h / 2.0, margin)
    loop = solids.side_handle_path(
        lambda z: body_radius_at(p, z), z_top, z_bottom, p.handle_reach, p.handle_style, inset=0.01
    )
    loop[:, 0] *= -1.0  # the handle sits at -x
    handle = solids.sweep(loop, p.handle_thickness, 1.25 * p.handle_thickness, sides=16, plane_normal=y_axis)

    solid = solids.subtract(solids.union([body, spout, handle]), [bore])
    z_mid = (z_top + z_bottom) / 2.0
    keypoints = {
        "handle_grip": solids.first_hit(solid, (-1.0, 0.0, z_mid), (1.0, 0.0, 0.0)),
        "spout_tip": curve[-1].copy(),
    }
    return solid, keypoints
