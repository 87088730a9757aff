"""Placing a keypoint by the local deformation that matched surface anchors around it describe.

A keypoint on a part whose appearance is the same along it (the middle of a uniform blade, the centre of a
handle) gets feature votes scattered along that part; the vote cannot say where along it the point is. The
anchors' matches can: distinctive places near it (the heel, the tip, the handle's butt) land where they
belong, and the map that carries them carries the keypoint too. Here that map is a moving-least-squares
affine fit, one scale and offset per canonical axis, with the anchors weighted by their match similarity
and by a Gaussian of their distance to the keypoint (Schaefer et al., "Image deformation using moving least
squares", 2006). ``fuse`` then weighs the fit against the vote by their uncertainties, so the vote keeps
the directions in which it is sharp (across the blade) and the fit takes those in which it is not.

Plain numpy, used by ``affordgen_ops.correspondence``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AnchorMatches:
    """Source surface anchors and where each landed on the target (both in canonical frames)."""

    source: np.ndarray  #: (n, 3)
    target: np.ndarray  #: (n, 3) similarity-weighted mean of the anchor's matches over the views that see it
    weight: np.ndarray  #: (n,) mean similarity of those matches; 0 for an anchor seen in fewer than two views


def match_anchors(source_points: np.ndarray, anchor_index: np.ndarray, target_points: np.ndarray,
                  similarity: np.ndarray, distinctiveness: np.ndarray | None = None,
                  min_views: int = 2) -> AnchorMatches:
    """Collapse per-view matches (one row per view and anchor) into one target point per anchor.

    ``anchor_index`` says which of ``source_points`` each row matched. An anchor seen in fewer than
    ``min_views`` views has no second opinion and gets no weight. ``distinctiveness`` (per anchor, from the
    source alone) multiplies the weight: a point that looks like places far from it on its own mesh (the
    middle of a uniform blade) matches anywhere along them, and the fit should lean on the heel and the tip.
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
    if distinctiveness is not None:
        weight = weight * np.clip(distinctiveness, 0.0, None)
    return AnchorMatches(np.asarray(source_points, dtype=float), target, weight)


def local_affine(matches: AnchorMatches, point: np.ndarray, radius: float, scale: float,
                 ridge: float = 1e-3) -> np.ndarray:
    """Where the per-axis affine map fitted to the anchors around ``point`` carries it.

    ``radius`` is the width of the locality kernel (source units); ``scale`` the overall target/source size
    ratio, which a small ``ridge`` pulls each axis's scale toward, so an axis the anchors barely span (a
    blade's thickness) keeps the overall scale instead of a wild one.
    """
    offsets = matches.source - point
    w = matches.weight * np.exp(-(offsets**2).sum(1) / (2 * radius**2))
    total = w.sum()
    if total <= 0:
        raise ValueError("no weighted anchor near the point")
    src_mean = (w[:, None] * matches.source).sum(0) / total
    tgt_mean = (w[:, None] * matches.target).sum(0) / total
    ds, dt = matches.source - src_mean, matches.target - tgt_mean
    lam = ridge * total * radius**2
    axis_scale = ((w[:, None] * ds * dt).sum(0) + lam * scale) / ((w[:, None] * ds**2).sum(0) + lam)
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
