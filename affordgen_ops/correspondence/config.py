"""Every knob of the transfer, and the defaults a pair of categories gets (placement, alignment, prior).

The placement a pair ends with is also what the ``keypoint_correspondences`` asset's code_version follows
(``PLACEMENT_VERSIONS``, ``code_version``), so a change to one placement marks stale only what it places.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from affordgen_ops.correspondence.features import FeatureBackend, make_backend
from affordgen_ops.correspondence.flips import alignment_name
from affordgen_ops.correspondence.rendering import ViewRig

#: Categories whose in-category transfers end with the anchors' fit (``placement="anchors"``), chosen by
#: measurement (docs/correspondence.md): a knife's blade_mid and handle_center lie along parts that look the
#: same all along, and the fit beats the vote on every knife keypoint. Teapots and knife -> saw measure worse
#: with the fit. Mugs measure better with it (medians, and mug hanging 84 against 77 of 100) but keep the
#: vote until every mug figure is re-measured with it (docs/correspondence.md, "Placement by measurement").
ANCHOR_PLACEMENT: frozenset[str] = frozenset({"knife"})
#: The version of what each placement computes, for the ``keypoint_correspondences`` asset's code_version: a
#: change to one placement marks stale only the partitions it places ("anchors" 4: anchors whose views
#: disagree, and anchors the fit does not explain, are weighed down; the bounding box's ends join the fit).
#: (Both 5 / "vote" 4: a hole keypoint ends at the loop's point of most clearance, ``refine_holes``.)
PLACEMENT_VERSIONS: dict[str, str] = {"vote": "4", "anchors": "5"}


@dataclass(frozen=True)
class CorrespondenceConfig:
    """Every knob of the transfer; defaults were chosen by measurement (docs/correspondence.md)."""

    backend: str = "dinov2"  #: one of ``affordgen_ops.correspondence.features.BACKENDS``
    weights: str | None = None  #: checkpoint path for ``dinov2-file``
    layer: int = 9  #: DINOv2 block whose patch tokens are the features (1-12)
    image_size: int = 224  #: rendered image side in pixels (a multiple of 14 for DINOv2)
    n_views: int = 8
    elevations_deg: tuple[float, ...] = (20.0, 50.0)
    fov_deg: float = 40.0
    m_neighbours: int = 30  #: surface points nearest the source keypoint that vote
    surface_samples: int = 10000  #: points sampled evenly on the source surface to pick neighbours from
    match_grid: int = 56  #: features are upsampled to this grid before the argmax (56 at 224: 4 px cells)
    visibility_tolerance: float = 0.01  #: fraction of the bounding-box diagonal
    #: Candidate flips of the source: a set name of ``FLIP_SETS`` or explicit names; ``config_for`` picks
    #: "rotations" for a category pair without an alignment (``alignment_name``).
    flips: tuple[str, ...] | str = "symmetry"
    #: Rotation (a ``FLIPS``/``AXIS_ROTATIONS`` name) taking the source's canonical frame into the target
    #: category's; ``config_for`` sets it from ``alignment_name`` (conventions).
    alignment: str = "identity"
    #: How the flip is chosen: "similarity" (mean similarity of the keypoints' votes), "object" (mean
    #: similarity of matches of points all over the source) or "prior" (keypoint votes' similarity times
    #: their agreement with the flipped source point in the size-normalised frame).
    flip_score: str = "similarity"
    prior_sigma: float = 0.25  #: width of the "prior" agreement, in bounding-sphere radii
    #: When set, each vote's weight is also multiplied by its agreement with the flipped source point in the
    #: size-normalised frame (a Gaussian of this width in bounding-sphere radii); None: similarity alone.
    #: Within a category the canonical frames and proportions agree, so among votes that look alike the ones
    #: where the canonical space puts them are preferred: along a smooth part (a handle's arc, a blade) the
    #: similarity is nearly flat and the plain average drifts along it (docs/correspondence.md).
    #: ``config_for`` turns it off across categories, whose proportions differ.
    vote_prior_sigma: float | None = 0.07
    object_points: int = 256  #: source surface points whose matches score a flip under "object"
    #: Another flip replaces the identity only if it scores this much higher (ties keep the canonical pose).
    flip_margin: float = 0.02
    #: "mean" (the paper's weighted average) or "robust" (iteratively drop votes far from the estimate).
    aggregation: str = "robust"
    robust_radius: float = 0.15  #: votes farther than this (fraction of target diagonal) are dropped
    similarity_power: float = 1.0  #: votes are weighted by similarity ** power
    offset_correction: bool = True  #: each vote also carries its neighbour's offset to the keypoint
    #: Fine stage after the feature vote: "icp" aligns the source's surface around the keypoint (scaled by the
    #: bounding spheres) to the target's surface around the estimate (open3d ICP) and moves the estimate with
    #: it; "none" keeps the vote.
    refine: str = "icp"
    refine_radius: float = 0.12  #: source surface within this fraction of its diagonal is the patch
    #: ICP is used for a keypoint only if it can undo a known shift of the source patch on the source itself
    #: (``icp_can_place``): a patch that slides along itself (a handle's arc, a blade's flat) would drag the
    #: estimate along it; the share of the shift recovered, in the worst of six directions, must reach this.
    refine_check: float = 0.25
    #: Zoomed re-match after the coarse vote (0: none): the source around its keypoint and the target around the
    #: coarse estimate are rendered again by this many cameras (the coarse directions that see most of the
    #: keypoint's neighbours on the source), each framing a sphere ``zoom_fraction`` of the bounding-sphere
    #: radius, and matched and averaged exactly as the coarse stage; the zoomed average replaces the estimate.
    #: Meant for thin parts (a handle gets a few feature patches of a 224 px view); measured worse than the
    #: coarse vote on teapots (docs/correspondence.md), so off by default.
    zoom_views: int = 0
    zoom_fraction: float = 0.4
    #: The last step: "vote" keeps the estimate above; "anchors" fuses it with where the local affine map of
    #: matched surface anchors around the keypoint carries it (``affordgen_ops.correspondence.anchors``), each
    #: weighted by its uncertainty, so along a part whose features are the same everywhere (a blade's length) the
    #: anchors decide. None: the category's default (``config_for``, ``ANCHOR_PLACEMENT``), "vote" when none is known.
    placement: str | None = None
    anchor_points: int = 1600  #: source surface points matched as anchors
    anchor_radius: float = 0.35  #: locality of the anchors' fit, in source bounding-sphere radii
    anchor_sigma: float = 0.01  #: the fit's assumed error, fraction of the target's diagonal
    #: An anchor's weight is also (1 - its best similarity, on the source itself, to points farther than this
    #: fraction of the diagonal) ** ``anchor_distinct_power``: the heel and tip count, the blade's flat barely.
    anchor_distinct_radius: float = 0.05
    anchor_distinct_power: float = 2.0
    #: An anchor whose views put it in different places is weighed down by exp(-s^2 / 2 (this x the target's
    #: diagonal)^2), s its matches' spread; None weighs consistent and inconsistent anchors alike.
    anchor_view_spread: float | None = 0.04
    #: The fit is refitted (4 times) with each anchor weighed by a Gaussian of its residual, this fraction of
    #: the target's diagonal wide; None fits once.
    anchor_residual: float | None = 0.025
    #: Each end of each canonical axis (the bounding box's faces) joins the fit of that axis as an anchor this
    #: many times the best anchor's weight; None leaves the ends out.
    anchor_extreme_weight: float | None = 100.0
    #: A keypoint naming a hole (``holes.HOLE_KEYPOINTS``: ``handle_hole``) ends at the point of most clearance
    #: enclosed by the loop near the estimate (``holes.refine_hole``), what a prong must pass through; its votes
    #: are the least sure of any keypoint (issue 17: confidence 0.08 on ``mug_c``).
    refine_holes: bool = True
    #: A keypoint naming the middle of an edge (``edges.EDGE_KEYPOINTS``: ``blade_edge_mid``) ends at the middle
    #: of the blade's cutting edge found on the mesh (``edges.refine_edge``): votes wander along a blade that
    #: looks the same end to end (issue 17: 12 mm toward the heel on ``knife_generated_4003``).
    refine_edges: bool = True
    seed: int = 0

    def rig(self) -> ViewRig:
        return ViewRig(n_views=self.n_views, elevations_deg=tuple(self.elevations_deg), fov_deg=self.fov_deg)

    def replace(self, **changes: Any) -> CorrespondenceConfig:
        return dataclasses.replace(self, **changes)


def config_for(source_category: str | None, target_category: str | None,
               base: CorrespondenceConfig | None = None) -> CorrespondenceConfig:
    """The config for a pair of categories: the pair's alignment (``alignment_name``) when a task relates them;
    a pair without one tries every axis rotation and keeps the one whose keypoint matches look most alike."""
    base = config_for_aligned(source_category, target_category, base)
    if not source_category or not target_category or source_category == target_category:
        return base
    alignment = alignment_name(source_category, target_category)
    if alignment is not None:
        return base.replace(alignment=alignment)
    if base.flips == "symmetry":
        return base.replace(flips="rotations", flip_score="similarity")
    return base


def config_for_aligned(source_category: str | None, target_category: str | None,
                       base: CorrespondenceConfig | None = None) -> CorrespondenceConfig:
    """The config for a pair whose source is already in the target category's frame (a ``TaskSource``):
    the pair's placement (``ANCHOR_PLACEMENT``) and, across categories, no canonical-position vote prior,
    which holds only where proportions agree (docs/correspondence.md)."""
    base = base or CorrespondenceConfig()
    if base.placement is None:
        anchored = source_category == target_category and source_category in ANCHOR_PLACEMENT
        base = base.replace(placement="anchors" if anchored else "vote")
    if source_category and target_category and source_category != target_category:
        base = base.replace(vote_prior_sigma=None)
    return base


def code_version(source_category: str | None, target_category: str | None) -> str:
    """The version of the pair's default transfer (its placement's ``PLACEMENT_VERSIONS`` entry)."""
    return PLACEMENT_VERSIONS[config_for_aligned(source_category, target_category).placement or "vote"]


def backend_for(config: CorrespondenceConfig) -> FeatureBackend:
    return make_backend(config.backend, layer=config.layer, weights=config.weights, fpfh_grid=config.match_grid)
