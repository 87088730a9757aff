"""The anchors' local affine fit and its fusion with the vote, on synthetic cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from affordgen_ops.correspondence.anchors import (
    AnchorMatches,
    bounding_extremes,
    fuse,
    local_affine,
    match_anchors,
    vote_covariance,
)


def _bar(n: int = 400, seed: int = 0) -> np.ndarray:
    """Points on a long thin bar along x (a blade and handle in one), 0.3 x 0.04 x 0.01."""
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.15, -0.02, -0.005], [0.15, 0.02, 0.005], size=(n, 3))


def test_a_per_axis_affine_map_is_recovered_exactly() -> None:
    source = _bar()
    scale, shift = np.array([1.3, 0.8, 1.1]), np.array([0.01, -0.02, 0.003])
    matches = AnchorMatches(source, source * scale + shift, np.ones(len(source)))
    point = np.array([0.05, 0.004, 0.0])
    np.testing.assert_allclose(local_affine(matches, point, radius=0.1, scale=1.0, ridge=0.0),
                               point * scale + shift, atol=1e-9)


def test_the_fit_is_local() -> None:
    """Handle (x < 0) kept, blade (x > 0) stretched by half: a point mid-blade follows the blade's stretch."""
    source = _bar()
    target = source.copy()
    target[source[:, 0] > 0, 0] *= 1.5
    matches = AnchorMatches(source, target, np.ones(len(source)))
    point = np.array([0.075, 0.0, 0.0])  # truth: 0.1125
    local = local_affine(matches, point, radius=0.04, scale=1.0)
    whole = local_affine(matches, point, radius=10.0, scale=1.0)
    assert abs(local[0] - 0.1125) < 0.004
    assert abs(local[0] - 0.1125) < 0.5 * abs(whole[0] - 0.1125)


def test_a_thin_axis_keeps_the_overall_scale() -> None:
    """Anchors that all lie in one plane say nothing about the scale across it; the ridge supplies it."""
    source = _bar()
    source[:, 2] = 0.0
    matches = AnchorMatches(source, 2.0 * source, np.ones(len(source)))
    out = local_affine(matches, np.array([0.0, 0.0, 0.01]), radius=0.1, scale=2.0)
    assert out[2] == pytest.approx(0.02)


def test_unseen_or_single_view_anchors_carry_no_weight() -> None:
    """One target point per anchor (similarity-weighted); weight = mean similarity x distinctiveness."""
    source = _bar(4)
    index = np.array([0, 0, 1, 2, 2, 2])
    target_points = np.array([[1.0, 0, 0], [3.0, 0, 0], [5.0, 0, 0], [1.0, 1, 1], [1.0, 1, 1], [1.0, 1, 1]])
    similarity = np.array([0.5, 0.5, 0.9, 0.6, 0.6, 0.6])
    matches = match_anchors(source, index, target_points, similarity)
    np.testing.assert_allclose(matches.target[0], [2.0, 0, 0])
    np.testing.assert_allclose(matches.weight, [0.5, 0.0, 0.6, 0.0])
    distinct = match_anchors(source, index, target_points, similarity, distinctiveness=np.array([0.2, 1, 0.5, 1]))
    np.testing.assert_allclose(distinct.weight, [0.1, 0.0, 0.3, 0.0])
    with pytest.raises(ValueError):
        local_affine(AnchorMatches(source, source, np.zeros(4)), source[0], radius=0.1, scale=1.0)


def test_anchors_whose_views_disagree_are_weighed_down() -> None:
    """Anchor 0's two views agree; anchor 1's land 4 cm apart (one matched the wrong place)."""
    source = _bar(2)
    index = np.array([0, 0, 1, 1])
    target_points = np.array([[0.10, 0, 0], [0.10, 0, 0], [0.10, 0, 0], [0.14, 0, 0]])
    similarity = np.full(4, 0.8)
    plain = match_anchors(source, index, target_points, similarity)
    checked = match_anchors(source, index, target_points, similarity, view_spread=0.01)
    np.testing.assert_allclose(plain.weight, [0.8, 0.8])
    assert checked.weight[0] == pytest.approx(0.8)
    # spread^2 = mean squared distance from their mean (2 cm each side): exp(-0.02^2 / (2 * 0.01^2))
    assert checked.weight[1] == pytest.approx(0.8 * np.exp(-2.0))
    np.testing.assert_allclose(checked.target, plain.target)


def test_reweighting_by_residual_ignores_a_few_consistently_wrong_anchors() -> None:
    """A fifth of the anchors near the point all landed 3 cm off along x; the true map is a pure scale."""
    source = _bar(500, seed=2)
    target = 1.2 * source
    wrong = np.abs(source[:, 0] - 0.05) < 0.03
    wrong &= np.random.default_rng(3).random(len(source)) < 0.4
    target[wrong, 0] -= 0.03
    matches = AnchorMatches(source, target, np.ones(len(source)))
    point = np.array([0.05, 0.0, 0.0])  # truth: 0.06
    plain = local_affine(matches, point, radius=0.05, scale=1.2)
    robust = local_affine(matches, point, radius=0.05, scale=1.2, residual=0.005)
    assert abs(plain[0] - 0.06) > 0.004
    assert abs(robust[0] - 0.06) < 0.1 * abs(plain[0] - 0.06)
    clean = AnchorMatches(source, 1.2 * source, np.ones(len(source)))
    np.testing.assert_allclose(local_affine(clean, point, 0.05, 1.2, residual=0.005), 1.2 * point, atol=1e-9)


def test_bounding_extremes_pair_the_boxes_ends() -> None:
    """Each axis's ends: the centroid of the source vertices on that face, and the target's bounds."""
    box = trimesh.creation.box(extents=(0.3, 0.04, 0.01))
    ends = bounding_extremes(box.vertices, np.array([[-0.2, -0.03, 0.0], [0.1, 0.03, 0.02]]), 5.0, 1e-6)
    np.testing.assert_allclose(ends.source[0], [[-0.15, 0, 0], [0.15, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(ends.source[2], [[0, 0, -0.005], [0, 0, 0.005]], atol=1e-12)
    np.testing.assert_allclose(ends.target, [[-0.2, 0.1], [-0.03, 0.03], [0.0, 0.02]])
    assert ends.weight == 5.0


def test_the_boxes_ends_correct_anchors_that_drift_toward_the_middle() -> None:
    """Every anchor landed at 0.8 x where it belongs along x (features that place the middle of a blade too
    near its heel); the boxes' ends, which the canonical frames agree on, pull the fit back toward the truth."""
    source = _bar(500, seed=4)
    target = source.copy()
    target[:, 0] *= 0.8
    matches = AnchorMatches(source, target, np.ones(len(source)))
    ends = bounding_extremes(source, np.array([source.min(0), source.max(0)]), weight=len(source), tolerance=0.002)
    point = np.array([0.1, 0.0, 0.0])  # truth: the identity, 0.1
    plain = local_affine(matches, point, radius=0.05, scale=1.0)
    with_ends = local_affine(matches, point, radius=0.05, scale=1.0, extremes=ends)
    assert plain[0] == pytest.approx(0.08, abs=1e-3)
    assert abs(with_ends[0] - 0.1) < 0.5 * abs(plain[0] - 0.1)
    np.testing.assert_allclose(with_ends[1:], plain[1:], atol=1e-3)  # y and z were right and stay so


def test_fusion_keeps_the_vote_where_it_is_sharp() -> None:
    """Votes scattered along x and tight across: x comes from the fit, y and z from the vote."""
    rng = np.random.default_rng(1)
    candidates = np.column_stack([rng.normal(0, 0.05, 200), rng.normal(0, 0.0005, 200), rng.normal(0, 0.0005, 200)])
    spread = vote_covariance(candidates, np.ones(200))
    vote, fit = np.array([0.03, 0.0, 0.0]), np.array([0.0, 0.01, 0.01])
    fused = fuse(vote, spread, fit, fit_sigma=0.005, floor_sigma=0.0005)
    assert abs(fused[0]) < 0.003
    assert abs(fused[1]) < 0.002 and abs(fused[2]) < 0.002
