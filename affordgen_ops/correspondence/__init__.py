"""Carry a source mesh's named keypoints onto a target mesh, both in their canonical frames (paper,
"Semantic Correspondence on 3D Meshes").

The method, as the paper states it: render source and target from the same ``n`` camera poses (one
renderer used the same way for both, each framed on its own bounding sphere), turn every image into a
dense feature map, take the ``m`` surface points nearest the source keypoint, project each into each view
where it is visible, find the target pixel of highest cosine similarity, unproject it with the target's
depth, and average the candidates weighted by their similarity. Two additions, each measured
(docs/correspondence.md): every vote carries its neighbour's offset to the keypoint and the average keeps the
votes near its densest cluster, within a category weighted also by agreement with the canonical position;
then, for keypoints whose patch ICP can place, a fine stage fits the source surface around the keypoint to
the target's by ICP.

Canonical poses can still be off by a symmetry (a flip about the up axis, a mirror), so the source is also
rendered under each candidate flip (``FLIPS``), the match is scored under each, and the best is kept (as
Robo-ABC does with rotated targets). Flipping the source, not the target, means the target's features are
computed once per target whatever the number of flips, and the source's once per source.

Across categories the source is first turned into the target category's canonical frame
(``conventions.category_alignment``, read off the tasks). Everything here is plain numpy/torch;
``transfer_keypoints`` (and ``transfer_canonical`` for stored canonical meshes) is what the CLI and the
Dagster asset call.

One module per step: ``config`` (the knobs, and the defaults per category pair), ``flips``, ``rendering`` and
``features`` (the views and their feature maps), ``views`` and ``source`` (prepared meshes, the source cache),
``voting``, ``zoom``, ``icp``, ``anchors``, ``transfer`` (the stages in order), ``results``, ``baseline`` and
``pictures``.
"""

from affordgen_ops.correspondence.anchors import EXTREME_TOLERANCE, VOTE_FLOOR
from affordgen_ops.correspondence.baseline import copy_baseline
from affordgen_ops.correspondence.config import (
    ANCHOR_PLACEMENT,
    PLACEMENT_VERSIONS,
    CorrespondenceConfig,
    backend_for,
    code_version,
    config_for,
    config_for_aligned,
)
from affordgen_ops.correspondence.flips import AXIS_ROTATIONS, FLIP_SETS, FLIPS, alignment_name, candidate_flips
from affordgen_ops.correspondence.pictures import correspondence_png
from affordgen_ops.correspondence.results import (
    HIGH_CONFIDENCE,
    CorrespondenceResult,
    KeypointVotes,
    TransferredKeypoint,
)
from affordgen_ops.correspondence.source import CACHE_VERSION, PreparedSource, clear_source_cache, prepare_source
from affordgen_ops.correspondence.transfer import CanonicalMeshLike, transfer_canonical, transfer_keypoints
from affordgen_ops.correspondence.views import PreparedViews, prepare_views

__all__ = [
    "ANCHOR_PLACEMENT",
    "AXIS_ROTATIONS",
    "CACHE_VERSION",
    "EXTREME_TOLERANCE",
    "FLIPS",
    "FLIP_SETS",
    "HIGH_CONFIDENCE",
    "PLACEMENT_VERSIONS",
    "VOTE_FLOOR",
    "CanonicalMeshLike",
    "CorrespondenceConfig",
    "CorrespondenceResult",
    "KeypointVotes",
    "PreparedSource",
    "PreparedViews",
    "TransferredKeypoint",
    "alignment_name",
    "backend_for",
    "candidate_flips",
    "clear_source_cache",
    "code_version",
    "config_for",
    "config_for_aligned",
    "copy_baseline",
    "correspondence_png",
    "prepare_source",
    "prepare_views",
    "transfer_canonical",
    "transfer_keypoints",
]
