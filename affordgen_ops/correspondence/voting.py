"""The paper's vote: each visible source neighbour matched to its most similar target pixel in the same view,
the candidates averaged by similarity (kept near their densest cluster), and the votes' confidence and flip score.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.correspondence.config import CorrespondenceConfig
from affordgen_ops.correspondence.rendering import project, visible
from affordgen_ops.correspondence.results import KeypointVotes
from affordgen_ops.correspondence.views import PreparedViews
from affordgen_ops.errors import AffordGenError


def seen_features(views: PreparedViews, i: int, points: np.ndarray,
                  config: CorrespondenceConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which of ``points`` view ``i`` sees (their indices), where they project (u, v) and the features there."""
    index = np.flatnonzero(visible(points, views.views[i], config.visibility_tolerance * views.diagonal))
    if len(index) == 0:
        return index, np.zeros((0, 2)), np.zeros((0, views.features.shape[-1]))
    uv, _ = project(points[index], views.views[i].camera)
    cells = np.clip(np.floor(uv / (config.image_size / config.match_grid)).astype(int), 0, config.match_grid - 1)
    return index, uv, views.features[i, cells[:, 1], cells[:, 0]]


def foreground_features(views: PreparedViews, i: int) -> tuple[np.ndarray, np.ndarray]:
    """View ``i``'s cells that hit the mesh: flat indices into the match grid, and their features."""
    flat = np.flatnonzero(views.cell_mask[i].ravel())
    return flat, views.features[i].reshape(-1, views.features.shape[-1])[flat]


def match_votes(source: PreparedViews, neighbours: np.ndarray, keypoint: np.ndarray, target: PreparedViews,
                config: CorrespondenceConfig) -> KeypointVotes:
    """Every (view, visible neighbour) of one keypoint matched to its best target pixel in the same view."""
    grid = config.match_grid
    scale = target.radius / source.radius
    rows: dict[str, list] = {k: [] for k in ("view", "sp", "spx", "tpx", "tp", "cand", "sim", "idx")}
    for i in range(len(source.views)):
        seen, uv, src_feats = seen_features(source, i, neighbours, config)
        if len(seen) == 0:
            continue
        pts = neighbours[seen]
        fg, tgt_feats = foreground_features(target, i)
        if len(fg) == 0:
            continue
        sims = src_feats @ tgt_feats.T
        best = np.argmax(sims, axis=1)
        flat = fg[best]
        r, c = np.divmod(flat, grid)
        tpts = target.cell_points[i, r, c]
        offset = (keypoint - pts) * scale if config.offset_correction else np.zeros_like(pts)
        rows["view"].append(np.full(len(pts), i))
        rows["idx"].append(seen)
        rows["sp"].append(pts)
        rows["spx"].append(uv)
        rows["tpx"].append(np.stack([target.cell_pixels[c], target.cell_pixels[r]], axis=1))
        rows["tp"].append(tpts)
        rows["cand"].append(tpts + offset)
        rows["sim"].append(sims[np.arange(len(pts)), best])
    if not rows["view"]:
        empty3 = np.zeros((0, 3))
        return KeypointVotes(np.zeros(0, int), empty3, np.zeros((0, 2)), np.zeros((0, 2)), empty3, empty3,
                             np.zeros(0), np.zeros(0, bool), np.zeros(0, int))
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    return KeypointVotes(view=cat["view"], source_point=cat["sp"], source_pixel=cat["spx"], target_pixel=cat["tpx"],
                         target_point=cat["tp"], candidate=cat["cand"], similarity=cat["sim"],
                         used=np.ones(len(cat["sim"]), bool), source_index=cat["idx"])


def vote_prior(votes: KeypointVotes, source: PreparedViews, target: PreparedViews, sigma: float) -> np.ndarray:
    """Agreement (0..1) of each vote with its source point, both centred and scaled by their bounding spheres."""
    src_norm = (votes.source_point - source.center) / source.radius
    tgt_norm = (votes.target_point - target.center) / target.radius
    return np.exp(-((src_norm - tgt_norm) ** 2).sum(1) / (2 * sigma**2))


def aggregate_votes(votes: KeypointVotes, diagonal: float, config: CorrespondenceConfig,
                    prior: np.ndarray | None = None) -> np.ndarray:
    """Weighted average of the candidates (the paper's), optionally re-centred on its inliers."""
    weights = np.clip(votes.similarity, 1e-6, None) ** config.similarity_power
    if prior is not None:
        weights = weights * np.clip(prior, 1e-6, None)
    estimate = (weights[:, None] * votes.candidate).sum(0) / weights.sum()
    if config.aggregation == "mean":
        return estimate
    if config.aggregation != "robust":
        raise AffordGenError(f"unknown aggregation {config.aggregation!r} (mean or robust)")
    # start from the weighted medoid: the vote with most weight near it, so one outlier cluster can't pull it
    dist = np.linalg.norm(votes.candidate[:, None] - votes.candidate[None], axis=2)
    radius = config.robust_radius * diagonal
    support = (weights[None] * (dist < radius)).sum(1)
    estimate = votes.candidate[int(np.argmax(support))]
    for _ in range(5):
        used = np.linalg.norm(votes.candidate - estimate, axis=1) < radius
        if not used.any():
            break
        new = (weights[used, None] * votes.candidate[used]).sum(0) / weights[used].sum()
        if np.allclose(new, estimate):
            break
        estimate = new
    votes.used = np.linalg.norm(votes.candidate - estimate, axis=1) < radius
    return estimate


def vote_confidence(votes: KeypointVotes, estimate: np.ndarray, diagonal: float) -> float:
    """Mean similarity of the votes times the share of vote weight within 5% of the diagonal of the answer.

    High only when the matches look alike *and* agree in 3D; votes scattered over the target give a low one.
    """
    if len(votes.similarity) == 0:
        return 0.0
    weights = np.clip(votes.similarity, 0.0, None)
    if weights.sum() <= 0:
        return 0.0
    near = np.linalg.norm(votes.candidate - estimate, axis=1) < 0.05 * diagonal
    agreement = float(weights[near].sum() / weights.sum())
    return float(np.clip(weights.mean(), 0.0, 1.0) * agreement)


def score_flip(votes: dict[str, KeypointVotes], source: PreparedViews, target: PreparedViews,
               object_votes: KeypointVotes | None, config: CorrespondenceConfig) -> float:
    """How well the source under a flip matches the target (higher is better)."""
    if config.flip_score == "object":
        if object_votes is None or len(object_votes.similarity) == 0:
            return float("-inf")
        return float(object_votes.similarity.mean())
    sims, agree = [], []
    for v in votes.values():
        if len(v.similarity) == 0:
            continue
        sims.append(v.similarity)
        agree.append(v.similarity * vote_prior(v, source, target, config.prior_sigma))
    if not sims:
        return float("-inf")
    if config.flip_score == "similarity":
        return float(np.concatenate(sims).mean())
    if config.flip_score == "prior":
        return float(np.concatenate(agree).mean())
    raise AffordGenError(f"unknown flip_score {config.flip_score!r} (similarity, object or prior)")
