"""Placing a keypoint by the local deformation that matched surface anchors around it describe.

A keypoint on a part whose appearance is the same along it (the middle of a uniform blade, the centre of a
handle) gets feature votes scattered along that part; the vote cannot say where along it the point is. The
anchors' matches can: distinctive places near it (the heel, the tip, the handle's butt) land where they
belong, and the map that carries them carries the keypoint too. Here that map is a moving-least-squares
affine fit, one scale and offset per canonical axis, with the anchors weighted by their match similarity
and by a Gaussian of their distance to the keypoint (Schaefer et al., "Image deformation using moving least
squares", 2006). Two kinds of bad match are weighed down: an anchor whose views disagree about where it
landed (a blade's tip matched to the tip in one view and halfway along the blade in another), and an anchor
the fit around the keypoint does not explain (iteratively reweighted least squares with a Gaussian of the
residual, a redescending M-estimator). The bounding box's ends join the anchors axis by axis: the
canonical frames agree on them (a knife's tip is its +x end), so where the features along a blade drift
toward its heel, the tip still says how long the blade is. ``fuse`` then weighs the fit against the vote by their
uncertainties, so the vote keeps the directions in which it is sharp (across the blade) and the fit takes
those in which it is not.

The anchors are a seeded subset of the source's even surface sample, weighted by how distinctive each looks on
the source itself, and matched onto the target by the keypoints' own vote (``match_source_anchors``); the fit and the
fusion are plain numpy (``local_affine``, ``fuse``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from affordgen_ops.correspondence.config import CorrespondenceConfig
from affordgen_ops.correspondence.results import KeypointVotes
from affordgen_ops.correspondence.source import PreparedSource
from affordgen_ops.correspondence.views import PreparedViews
from affordgen_ops.correspondence.voting import foreground_features, match_votes, seen_features
from affordgen_ops.sidecar import transform_points

#: A bounding box's end is the centroid of the vertices this close to it (fraction of the diagonal).
EXTREME_TOLERANCE = 0.005
#: The vote's uncertainty never goes below this (fraction of the target's diagonal) when it meets the fit.
VOTE_FLOOR = 0.005


@dataclass(frozen=True)
class AnchorMatches:
    """Source surface anchors and where each landed on the target (both in canonical frames)."""

    source: np.ndarray  #: (n, 3)
    target: np.ndarray  #: (n, 3) similarity-weighted mean of the anchor's matches over the views that see it
    weight: np.ndarray  #: (n,) mean similarity of those matches; 0 for an anchor seen in fewer than two views


def match_anchors(source_points: np.ndarray, anchor_index: np.ndarray, target_points: np.ndarray,
                  similarity: np.ndarray, distinctiveness: np.ndarray | None = None,
                  min_views: int = 2, view_spread: float | None = None) -> AnchorMatches:
    """Collapse per-view matches (one row per view and anchor) into one target point per anchor.

    ``anchor_index`` says which of ``source_points`` each row matched. An anchor seen in fewer than
    ``min_views`` views has no second opinion and gets no weight. ``distinctiveness`` (per anchor, from the
    source alone) multiplies the weight: a point that looks like places far from it on its own mesh (the
    middle of a uniform blade) matches anywhere along them, and the fit should lean on the heel and the tip.
    ``view_spread`` (target units), when given, multiplies the weight by exp(-s^2 / 2 view_spread^2), where
    s^2 is the similarity-weighted mean squared distance of the anchor's matches from their mean: views that
    disagree mean at least one of them matched the wrong place, and the mean of the two is neither.
    """
    n = len(source_points)
    sim = np.clip(similarity, 1e-6, None)
    weight_sum = np.bincount(anchor_index, weights=sim, minlength=n)
    counts = np.bincount(anchor_index, minlength=n)
    target = np.zeros((n, 3))
    for axis in range(3):
        target[:, axis] = np.bincount(anchor_index, weights=sim * target_points[:, axis], minlength=n)
    seen = counts > 0
    target[seen] /= weight_sum[seen, None]
    weight = np.where(counts >= min_views, weight_sum / np.maximum(counts, 1), 0.0)
    if view_spread is not None:
        sq = ((target_points - target[anchor_index]) ** 2).sum(1)
        spread2 = np.bincount(anchor_index, weights=sim * sq, minlength=n) / np.maximum(weight_sum, 1e-12)
        weight = weight * np.exp(-spread2 / (2 * view_spread**2))
    if distinctiveness is not None:
        weight = weight * np.clip(distinctiveness, 0.0, None)
    return AnchorMatches(np.asarray(source_points, dtype=float), target, weight)


@dataclass(frozen=True)
class Extremes:
    """Each canonical axis's two ends on the source and on the target: a correspondence every pair of meshes
    canonicalised alike has (the copy baseline rests on it), which the fit uses axis by axis (a knife's tip
    is its +x end whatever its features say)."""

    source: np.ndarray  #: (3, 2, 3) per axis, (min end, max end): where on the source that end is
    target: np.ndarray  #: (3, 2) per axis, (min, max): the target's bounding box
    weight: float  #: what each end counts for, in anchor weight


def bounding_extremes(source_vertices: np.ndarray, target_bounds: np.ndarray, weight: float,
                      tolerance: float) -> Extremes:
    """The ends of the source's bounding box along each axis (the centroid of the vertices within
    ``tolerance`` of it, so a flat face's end sits in its middle) paired with the target's box."""
    v = np.asarray(source_vertices, dtype=float)
    lo, hi = v.min(0), v.max(0)
    ends = np.array([[v[v[:, k] <= lo[k] + tolerance].mean(0), v[v[:, k] >= hi[k] - tolerance].mean(0)]
                     for k in range(3)])
    return Extremes(ends, np.asarray(target_bounds, dtype=float).T.copy(), float(weight))


def local_affine(matches: AnchorMatches, point: np.ndarray, radius: float, scale: float,
                 ridge: float = 1e-3, residual: float | None = None, iterations: int = 4,
                 extremes: Extremes | None = None) -> np.ndarray:
    """Where the per-axis affine map fitted to the anchors around ``point`` carries it.

    ``radius`` is the width of the locality kernel (source units); ``scale`` the overall target/source size
    ratio, which a small ``ridge`` pulls each axis's scale toward, so an axis the anchors barely span (a
    blade's thickness) keeps the overall scale instead of a wild one. ``residual`` (target units), when
    given, refits ``iterations`` times with each anchor's weight times exp(-r^2 / 2 residual^2), r its
    distance from where the previous fit carries it: a few consistently wrong matches stop bending the map.
    ``extremes`` adds, on each axis, the bounding box's two ends as anchors of that axis alone, weighted
    by the same locality kernel and never reweighted.
    """
    offsets = matches.source - point
    prior = matches.weight * np.exp(-(offsets**2).sum(1) / (2 * radius**2))
    if prior.sum() <= 0:
        raise ValueError("no weighted anchor near the point")
    if extremes is None:
        end_s, end_t, end_w = np.zeros((3, 0)), np.zeros((3, 0)), np.zeros((3, 0))
    else:
        end_s = extremes.source[np.arange(3), :, np.arange(3)]  # (3, 2): axis k's ends, coordinate k
        end_t = extremes.target
        end_w = extremes.weight * np.exp(-((extremes.source - point) ** 2).sum(2) / (2 * radius**2))
    w = prior
    for _ in range(1 + (iterations if residual is not None else 0)):
        total = w.sum() + end_w.sum(1)  # (3,) per axis
        src_mean = ((w[:, None] * matches.source).sum(0) + (end_w * end_s).sum(1)) / total
        tgt_mean = ((w[:, None] * matches.target).sum(0) + (end_w * end_t).sum(1)) / total
        ds, dt = matches.source - src_mean, matches.target - tgt_mean
        es, et = end_s - src_mean[:, None], end_t - tgt_mean[:, None]
        lam = ridge * total * radius**2
        axis_scale = (((w[:, None] * ds * dt).sum(0) + (end_w * es * et).sum(1) + lam * scale)
                      / ((w[:, None] * ds**2).sum(0) + (end_w * es**2).sum(1) + lam))
        if residual is not None:
            r2 = ((tgt_mean + axis_scale * ds - matches.target) ** 2).sum(1)
            w = prior * np.exp(-r2 / (2 * residual**2))
    return tgt_mean + axis_scale * (point - src_mean)


def vote_covariance(candidates: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted covariance (3x3) of a keypoint's vote candidates: how far the vote is from sure, per direction."""
    w = np.clip(weights, 1e-6, None)
    mean = (w[:, None] * candidates).sum(0) / w.sum()
    d = candidates - mean
    return (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / w.sum()


def fuse(vote: np.ndarray, vote_cov: np.ndarray, fit: np.ndarray, fit_sigma: float,
         floor_sigma: float) -> np.ndarray:
    """Product of two Gaussians: the vote (its candidates' covariance plus a floor) and the fit (isotropic)."""
    vote_info = np.linalg.inv(vote_cov + floor_sigma**2 * np.eye(3))
    fit_info = np.eye(3) / fit_sigma**2
    return np.linalg.solve(vote_info + fit_info, vote_info @ vote + fit_info @ fit)


def _distinctiveness(flipped: PreparedViews, points: np.ndarray, config: CorrespondenceConfig) -> np.ndarray:
    """Per point, averaged over the views that see it: 1 - its best feature similarity to the source's own
    pixels farther than ``anchor_distinct_radius`` of the diagonal from it (0 for a point no view sees)."""
    total, seen_in = np.zeros(len(points)), np.zeros(len(points))
    for i in range(len(flipped.views)):
        index, _, own = seen_features(flipped, i, points, config)
        foreground, others = foreground_features(flipped, i)
        if len(index) == 0 or len(foreground) == 0:
            continue
        where = flipped.cell_points[i].reshape(-1, 3)[foreground]
        far = cdist(points[index], where) > config.anchor_distinct_radius * flipped.diagonal
        best_far = np.where(far, own @ others.T, -1.0).max(1)
        total[index] += 1.0 - best_far
        seen_in[index] += 1
    return np.where(seen_in > 0, total / np.maximum(seen_in, 1), 0.0)


def _source_anchors(source: PreparedSource, flip: str, matrix: np.ndarray,
                    config: CorrespondenceConfig) -> tuple[np.ndarray, np.ndarray]:
    """The anchors (a seeded subset of the source's even surface sample) under ``flip`` and their weights from
    the source alone (distinctiveness ** power); made once per source, flip and setting."""
    key = (flip, config.anchor_points, config.anchor_distinct_radius, config.anchor_distinct_power, config.seed)
    if key not in source.anchors:
        rng = np.random.default_rng(config.seed)
        count = min(config.anchor_points, len(source.samples))
        points = transform_points(matrix, source.samples[rng.choice(len(source.samples), count, replace=False)])
        distinct = _distinctiveness(source.flipped[flip], points, config)
        source.anchors[key] = (points, np.clip(distinct, 0.0, None) ** config.anchor_distinct_power)
    return source.anchors[key]


def match_source_anchors(source: PreparedSource, flip: str, matrix: np.ndarray, target: PreparedViews,
                         config: CorrespondenceConfig) -> AnchorMatches:
    """The source's anchors matched onto the target under ``flip``, weighted by how distinctive they are."""
    points, weights = _source_anchors(source, flip, matrix, config)
    votes = match_votes(source.flipped[flip], points, points.mean(0), target, config)
    spread = None if config.anchor_view_spread is None else config.anchor_view_spread * target.diagonal
    return match_anchors(points, votes.source_index, votes.target_point, votes.similarity, weights,
                         view_spread=spread)


def box_ends(anchors: AnchorMatches, source: PreparedViews, target: PreparedViews,
             config: CorrespondenceConfig) -> Extremes | None:
    """The bounding boxes' ends the fit uses on this target (``anchor_extreme_weight``), made once per target."""
    if config.anchor_extreme_weight is None:
        return None
    return bounding_extremes(source.mesh.vertices, target.mesh.bounds,
                             config.anchor_extreme_weight * float(anchors.weight.max(initial=0.0)),
                             EXTREME_TOLERANCE * source.diagonal)


def fuse_with_anchors(anchors: AnchorMatches, extremes: Extremes | None, votes: KeypointVotes, estimate: np.ndarray,
                      keypoint: np.ndarray, source: PreparedViews, target: PreparedViews,
                      config: CorrespondenceConfig) -> np.ndarray:
    """``estimate`` fused with the anchors' local affine fit at ``keypoint`` (flipped source frame)."""
    residual = None if config.anchor_residual is None else config.anchor_residual * target.diagonal
    try:
        fit = local_affine(anchors, keypoint, config.anchor_radius * source.radius, target.radius / source.radius,
                           residual=residual, extremes=extremes)
    except ValueError:  # no anchor near the keypoint matched in two views: the vote is all there is
        return estimate
    used = votes.used if votes.used.any() else np.ones(len(votes.similarity), bool)
    spread = vote_covariance(votes.candidate[used], votes.similarity[used])
    return fuse(estimate, spread, fit, config.anchor_sigma * target.diagonal, VOTE_FLOOR * target.diagonal)
