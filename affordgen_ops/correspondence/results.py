"""What a transfer answers: each keypoint's votes, its place on the target, and the CLI's JSON of it all."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from affordgen_ops.correspondence.config import CorrespondenceConfig

#: A transferred keypoint with at least this confidence counts as confident (the benchmark's
#: "confidently wrong" rate counts those more than 10% of the diagonal off).
HIGH_CONFIDENCE = 0.5


@dataclass
class KeypointVotes:
    """The per-view candidates of one keypoint: one row per (view, visible neighbour)."""

    view: np.ndarray  #: (k,) view index
    source_point: np.ndarray  #: (k, 3) neighbour on the (flipped) source, canonical
    source_pixel: np.ndarray  #: (k, 2) where it projects, (u, v)
    target_pixel: np.ndarray  #: (k, 2) best-matching target pixel, (u, v)
    target_point: np.ndarray  #: (k, 3) that pixel unprojected with the target's depth, canonical
    candidate: np.ndarray  #: (k, 3) the vote's position for the keypoint (target point + offset)
    similarity: np.ndarray  #: (k,) cosine similarity of the match
    used: np.ndarray  #: (k,) bool, kept by the aggregation
    source_index: np.ndarray | None = None  #: (k,) which of the voting source points the row is

    def to_json(self) -> dict[str, list]:
        return {k: np.asarray(v).tolist() for k, v in dataclasses.asdict(self).items()}


@dataclass
class TransferredKeypoint:
    name: str
    canonical: np.ndarray  #: (3,) in the target's canonical frame
    voted: np.ndarray  #: (3,) the feature vote alone, before the geometric refinement
    raw: np.ndarray | None  #: (3,) in the target's raw frame, when its raw_to_canonical is known
    confidence: float  #: 0..1, see ``vote_confidence``
    votes: KeypointVotes
    #: the zoomed re-match's votes (``zoom_views`` > 0), source and target views around the coarse estimate
    zoom_votes: KeypointVotes | None = None


@dataclass
class CorrespondenceResult:
    """Keypoints on the target, the flip chosen, and what produced them."""

    keypoints: dict[str, TransferredKeypoint]
    flip: str
    flip_scores: dict[str, float]
    backend: str
    backend_description: str
    config: CorrespondenceConfig
    timings_s: dict[str, float] = field(default_factory=dict)

    def to_json(self, votes: bool = False) -> dict[str, Any]:
        """The CLI's JSON: ``keypoints``: name -> {raw, canonical, confidence} (plus the votes when asked)."""
        out: dict[str, Any] = {"keypoints": {}}
        for name, kp in self.keypoints.items():
            entry: dict[str, Any] = {
                "raw": None if kp.raw is None else [float(c) for c in kp.raw],
                "canonical": [float(c) for c in kp.canonical],
                "confidence": float(kp.confidence),
            }
            if votes:
                entry["voted"] = [float(c) for c in kp.voted]
                entry["votes"] = kp.votes.to_json()
                if kp.zoom_votes is not None:
                    entry["zoom_votes"] = kp.zoom_votes.to_json()
            out["keypoints"][name] = entry
        out["flip"] = self.flip
        out["flip_scores"] = {k: float(v) for k, v in self.flip_scores.items()}
        out["backend"] = self.backend
        out["backend_description"] = self.backend_description
        config = dataclasses.asdict(self.config)
        out["config"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.items()}
        return out
