"""A mesh of separate parts is decomposed part by part (``DecompositionConfig.split_parts``): nearly convex
parts become their own hull, the others go through CoACD, holes stay open, a single-part mesh is unchanged."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from affordgen_ops.sim.convex import (
    TEAPOT_DECOMPOSITION,
    DecompositionConfig,
    decompose,
    nearly_convex,
    separate_parts,
)

REPO = Path(__file__).resolve().parent.parent
QUICK = DecompositionConfig(resolution=500, mcts_iterations=30)
SPLIT = replace(QUICK, split_parts=True)


def _ring() -> trimesh.Trimesh:
    """A flat ring (outer radius 5 cm, hole 3 cm): the hole must stay open."""
    return trimesh.creation.annulus(r_min=0.03, r_max=0.05, height=0.02, sections=48)


def _ring_and_box() -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    box.apply_translation((0.15, 0.0, 0.0))
    return trimesh.util.concatenate([_ring(), box])


def test_nearly_convex_tells_a_box_from_a_ring():
    assert nearly_convex(trimesh.creation.box(extents=(0.1, 0.2, 0.05)), 0.05)
    assert nearly_convex(trimesh.creation.icosphere(subdivisions=2, radius=0.04), 0.05)
    assert not nearly_convex(_ring(), 0.05)


def test_a_mesh_of_parts_keeps_its_convex_part_whole_and_its_hole_open():
    mesh = _ring_and_box()
    assert len(separate_parts(mesh)) == 2
    hulls = decompose(mesh, SPLIT)
    box_hulls = [h for h in hulls if h.centroid[0] > 0.1]
    assert len(box_hulls) == 1  # the box is its own hull, no CoACD cuts
    assert np.allclose(sorted(box_hulls[0].extents), [0.06, 0.06, 0.06], atol=1e-6)
    ring_hulls = [h for h in hulls if h.centroid[0] <= 0.1]
    assert len(ring_hulls) >= 3
    assert not any(h.contains(np.zeros((1, 3)))[0] for h in ring_hulls)  # the ring's centre is free
    assert "split_parts=True" in SPLIT.header("abc") and "split_parts" not in QUICK.header("abc")


def test_a_single_part_mesh_decomposes_as_without_splitting():
    ring = _ring()
    with_split, without = decompose(ring, SPLIT), decompose(ring, QUICK)
    assert len(with_split) == len(without)
    for a, b in zip(with_split, without, strict=True):
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_triangle_soup_is_decomposed_whole():
    """More pieces than ``MAX_SEPARATE_PARTS`` (a fragmented real mesh) is not split."""
    boxes = []
    for i in range(20):
        box = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
        box.apply_translation((0.02 * i, 0.0, 0.0))
        boxes.append(box)
    soup = trimesh.util.concatenate(boxes)
    assert separate_parts(soup) == [soup]


def test_the_real_teapot_body_is_one_hull_its_other_parts_coacds():
    """The Utah teapot (four open parts: body, lid, spout, handle), canonicalised as generation does."""
    from affordgen_ops.canonicalisation import canonicalize
    from affordgen_ops.meshes.io import load_mesh

    raw = REPO / "data" / "real_meshes" / "teapot_utah.obj"
    if not raw.exists():
        pytest.skip("no real meshes in this checkout")
    mesh = canonicalize(load_mesh(raw), "teapot").mesh
    parts = separate_parts(mesh)
    assert len(parts) == 4
    convex = [nearly_convex(p, TEAPOT_DECOMPOSITION.threshold) for p in parts]
    assert sum(convex) == 1  # the body
    body = parts[convex.index(True)]
    assert len(body.faces) == max(len(p.faces) for p in parts)
    hulls = decompose(mesh, TEAPOT_DECOMPOSITION)
    assert 8 <= len(hulls) <= 40
    assert any(np.allclose(h.bounds, body.convex_hull.bounds, atol=1e-9) for h in hulls)
