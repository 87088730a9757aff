"""Canonicalisation: every mesh of a category brought into that category's canonical frame, in metres.

The paper normalises each mesh's pose before correspondence (Omni6DPose for teapots and mugs, PCA
along the shortest axis for knives). Here the pose comes from a ``PoseEstimator``; the default,
``GeometricPoseEstimator``, enumerates orientations from PCA of area-weighted surface samples, the
convex hull's flat supports and the body's symmetry axis, scores them with category cues (flat base
down, opening up, handle or spout in the category's direction, blade edge toward -y, ...) and refines
the best one. Metric scale is the unit (m, dm, cm, mm, in) that makes the size plausible for the
category. Start with ``canonicalize(mesh, category)``.
"""

from affordgen_ops.canonicalisation.core import (
    CanonicalisationConfig,
    CanonicalResult,
    MeshQuality,
    canonicalize,
    canonicalize_file_for_store,
    repair_mesh,
    write_canonical,
)
from affordgen_ops.canonicalisation.estimators import (
    GeometricPoseEstimator,
    GeometricSettings,
    PoseCandidate,
    PoseEstimator,
    get_pose_estimator,
    pose_estimator_names,
    register_pose_estimator,
    rotation_error_deg,
    symmetry_rotations,
)
from affordgen_ops.canonicalisation.scale import NOMINAL, UNITS, UnitChoice, looks_unit_box, pick_unit

__all__ = [
    "NOMINAL",
    "UNITS",
    "CanonicalResult",
    "CanonicalisationConfig",
    "GeometricPoseEstimator",
    "GeometricSettings",
    "MeshQuality",
    "PoseCandidate",
    "PoseEstimator",
    "UnitChoice",
    "canonicalize",
    "canonicalize_file_for_store",
    "get_pose_estimator",
    "looks_unit_box",
    "pick_unit",
    "pose_estimator_names",
    "register_pose_estimator",
    "repair_mesh",
    "rotation_error_deg",
    "symmetry_rotations",
    "write_canonical",
]
