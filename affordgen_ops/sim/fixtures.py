"""Simple stand-in meshes per manipulated category, built with manifold3d, for tests and development.

They are not the mesh library (``affordgen_ops.meshes.generators`` is): they exist so that the
simulator's tests can run on a known shape with known keypoints whatever the library holds. Every
shape is watertight, in its category's canonical frame (``conventions.CANONICAL_DIRECTION``: z up,
resting on z = 0, footprint centred), in metres, with all of the category's named keypoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import trimesh

from affordgen_ops.conventions import KEYPOINTS

_SEGMENTS = 40


@dataclass(frozen=True)
class FixtureMesh:
    category: str
    mesh: trimesh.Trimesh  #: canonical frame, metres
    keypoints: dict[str, np.ndarray]  #: canonical frame


def _to_trimesh(shape: mf.Manifold) -> trimesh.Trimesh:
    out = shape.to_mesh()
    return trimesh.Trimesh(vertices=np.asarray(out.vert_properties)[:, :3], faces=np.asarray(out.tri_verts))


def _ring(center: tuple[float, float, float], major: float, minor: float) -> mf.Manifold:
    """A torus in the x-z plane (its hole along y) centred at ``center``."""
    section = mf.CrossSection.circle(minor, 24).translate((major, 0.0))
    torus = mf.Manifold.revolve(section, _SEGMENTS)  # axis z
    return torus.rotate((90.0, 0.0, 0.0)).translate(center)


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> mf.Manifold:
    size = np.subtract(hi, lo)
    return mf.Manifold.cube(tuple(size)).translate(tuple(lo))


def _canonical(category: str, shape: mf.Manifold, keypoints: dict[str, list[float]]) -> FixtureMesh:
    """Shift to the canonical frame's origin convention (footprint centred, resting on z = 0)."""
    mesh = _to_trimesh(shape)
    lo, hi = mesh.bounds
    offset = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    mesh.apply_translation(offset)
    kps = {k: np.asarray(v, dtype=float) + offset for k, v in keypoints.items()}
    assert set(kps) == set(KEYPOINTS[category]), category
    return FixtureMesh(category, mesh, kps)


def mug() -> FixtureMesh:
    """Hollow cylinder (r 4 cm, h 9 cm) with a ring handle toward +x: a genus-1 body."""
    r, h, wall, bottom = 0.04, 0.09, 0.005, 0.008
    ring_c, major, minor = (r + 0.015, 0.0, 0.047), 0.028, 0.0065
    body = mf.Manifold.cylinder(h, r, r, _SEGMENTS)
    cavity = mf.Manifold.cylinder(h, r - wall, r - wall, _SEGMENTS).translate((0, 0, bottom))
    shape = (body + _ring(ring_c, major, minor)) - cavity
    inner_edge = ring_c[0] + major - minor
    return _canonical(
        "mug",
        shape,
        {
            "handle_grip": [ring_c[0] + major + minor, 0.0, ring_c[2]],
            "handle_hole": [(r + inner_edge) / 2, 0.0, ring_c[2]],
            "pour_lip": [-r, 0.0, h],
        },
    )


def teapot() -> FixtureMesh:
    """Squashed sphere body, a straight spout rising toward +x and a ring handle at -x."""
    body = mf.Manifold.sphere(0.07, _SEGMENTS).scale((1.0, 1.0, 0.8)).translate((0, 0, 0.056))
    foot = mf.Manifold.cylinder(0.01, 0.045, 0.045, _SEGMENTS)
    lid = mf.Manifold.cylinder(0.02, 0.03, 0.02, _SEGMENTS).translate((0, 0, 0.1))
    spout = mf.Manifold.cylinder(0.09, 0.012, 0.008, 24).rotate((0, 50.0, 0)).translate((0.045, 0, 0.05))
    tip = np.array([0.045, 0.0, 0.05]) + 0.09 * np.array([np.sin(np.radians(50)), 0.0, np.cos(np.radians(50))])
    ring_c, major, minor = (-0.075, 0.0, 0.065), 0.035, 0.007
    shape = body + foot + lid + spout + _ring(ring_c, major, minor)
    return _canonical(
        "teapot",
        shape,
        {
            "handle_grip": [ring_c[0] - major - minor, 0.0, ring_c[2]],
            "spout_tip": tip.tolist(),
        },
    )


def _blade_tool(category: str, handle_len: float, blade_len: float, blade_width: float) -> FixtureMesh:
    handle = _box((-handle_len, -0.011, 0.0), (0.0, 0.011, 0.02))
    blade = _box((-0.005, -blade_width, 0.0), (blade_len, 0.006, 0.003))
    shape = handle + blade
    return _canonical(
        category,
        shape,
        {
            "handle_center": [-handle_len / 2, 0.0, 0.01],
            "blade_mid": [blade_len / 2, (0.006 - blade_width) / 2, 0.0015],
            "blade_edge_mid": [blade_len / 2, -blade_width, 0.0015],
        },
    )


def knife() -> FixtureMesh:
    """A flat box blade (edge toward -y) and a box handle, lying on the table."""
    return _blade_tool("knife", 0.11, 0.15, 0.026)


def saw() -> FixtureMesh:
    """Like the knife, larger, with the teeth toward -y."""
    return _blade_tool("saw", 0.12, 0.28, 0.05)


def handbag() -> FixtureMesh:
    """A box bag (30 x 10 x 18 cm) with an arched ring handle on top."""
    body = _box((-0.15, -0.05, 0.0), (0.15, 0.05, 0.18))
    ring_c, major, minor = (0.0, 0.0, 0.17), 0.08, 0.008
    handle = _ring(ring_c, major, minor) - _box((-0.2, -0.1, 0.0), (0.2, 0.1, 0.175))
    return _canonical(
        "handbag",
        body + handle,
        {
            "handle_grip": [0.0, 0.0, ring_c[2] + major + minor],
            "handle_hole": [0.0, 0.0, (0.18 + ring_c[2] + major - minor) / 2],
        },
    )


def shoe() -> FixtureMesh:
    """A sole with a hollow upper, open at the top, its heel counter at -x."""
    sole = _box((-0.13, -0.045, 0.0), (0.13, 0.045, 0.02))
    upper = _box((-0.13, -0.045, 0.0), (0.09, 0.045, 0.08)) - _box((-0.122, -0.037, 0.02), (0.082, 0.037, 0.1))
    toe = mf.Manifold.cylinder(0.05, 0.045, 0.03, _SEGMENTS).translate((0.09, 0.0, 0.0))
    toe = toe ^ _box((0.09, -0.05, 0.0), (0.14, 0.05, 0.05))
    return _canonical(
        "shoe",
        sole + upper + toe,
        {
            "heel_grip": [-0.126, 0.0, 0.08],
            "sole_center": [0.0, 0.0, 0.0],
            "toe_tip": [0.135, 0.0, 0.02],
        },
    )


FIXTURES = {"mug": mug, "teapot": teapot, "knife": knife, "saw": saw, "handbag": handbag, "shoe": shoe}


def fixture(category: str) -> FixtureMesh:
    """The stand-in mesh of ``category``."""
    return FIXTURES[category]()
