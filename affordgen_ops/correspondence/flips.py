"""Candidate symmetry flips and axis rotations of the source's canonical frame, and the category alignment.

Canonical poses can still be off by a symmetry (a flip about the up axis, a mirror), so the transfer tries the
source under each candidate and keeps the best; across categories the source is first turned into the target
category's frame by the alignment the tasks define (``conventions.category_alignment``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from affordgen_ops.conventions import category_alignment_4x4
from affordgen_ops.errors import AffordGenError

if TYPE_CHECKING:
    from affordgen_ops.correspondence.config import CorrespondenceConfig

#: Candidate symmetry flips of the canonical frame (about its origin, which the footprint is centred on).
FLIPS: dict[str, np.ndarray] = {
    "identity": np.diag([1.0, 1.0, 1.0, 1.0]),
    "rot_z_180": np.diag([-1.0, -1.0, 1.0, 1.0]),
    "mirror_y": np.diag([1.0, -1.0, 1.0, 1.0]),
    "rot_z_180_mirror_y": np.diag([-1.0, 1.0, 1.0, 1.0]),
}


def _axis_rotations() -> dict[str, np.ndarray]:
    """The 24 rotations that map axes onto axes, named by where x, y, z go (``rot_+z+y-x``: x to +z ...)."""
    import itertools

    out: dict[str, np.ndarray] = {}
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            linear = np.zeros((3, 3))
            for source_axis, (target_axis, sign) in enumerate(zip(perm, signs, strict=True)):
                linear[target_axis, source_axis] = sign
            if np.linalg.det(linear) < 0:
                continue
            name = "rot_" + "".join(("+" if sign > 0 else "-") + "xyz"[t] for t, sign in zip(perm, signs, strict=True))
            matrix = np.eye(4)
            matrix[:3, :3] = linear
            same = [k for k, v in FLIPS.items() if np.array_equal(v, matrix)]
            out[same[0] if same else name] = matrix
    return out


#: Across categories the canonical frames need not agree at all (a mug's handle points along +x, a handbag's
#: up): a pair no task relates (``alignment_name`` is None) tries every axis-aligned rotation of the source.
AXIS_ROTATIONS: dict[str, np.ndarray] = _axis_rotations()
#: Named candidate sets for ``CorrespondenceConfig.flips``.
FLIP_SETS: dict[str, tuple[str, ...]] = {"symmetry": tuple(FLIPS), "rotations": tuple(AXIS_ROTATIONS)}


def alignment_name(source_category: str, target_category: str) -> str | None:
    """The ``FLIPS``/``AXIS_ROTATIONS`` name of ``conventions.category_alignment`` for a pair (the single source
    of how one category's canonical frame sits in another's, from ``TASKS``), or None when no task relates them.

    The source is turned by it before any flip is tried, so that source and target share one canonical space
    (the paper's premise): teapot -> mug is a half turn about z, mug -> handbag takes x to +z, knife -> saw
    is the identity.
    """
    matrix = category_alignment_4x4(source_category, target_category)
    if matrix is None:
        return None
    for name, candidate in {**FLIPS, **AXIS_ROTATIONS}.items():
        if np.allclose(candidate, matrix):
            return name
    raise AffordGenError(f"alignment of {source_category} onto {target_category} is not an axis rotation")


def _flip(name: str) -> np.ndarray:
    if name in FLIPS:
        return FLIPS[name]
    if name in AXIS_ROTATIONS:
        return AXIS_ROTATIONS[name]
    raise AffordGenError(f"unknown flip {name!r} (choose from {', '.join(FLIPS)} or an axis rotation)")


def candidate_flips(flips: tuple[str, ...] | str) -> tuple[str, ...]:
    """The flip names a config asks for: a named set (``symmetry``, ``rotations``) or explicit names."""
    if isinstance(flips, str):
        try:
            return FLIP_SETS[flips]
        except KeyError:
            raise AffordGenError(f"unknown flip set {flips!r} (choose from {', '.join(FLIP_SETS)})") from None
    for name in flips:
        _flip(name)
    return tuple(flips)


def candidate_transform(config: CorrespondenceConfig, flip: str) -> np.ndarray:
    """The transform applied to the source for one candidate: the flip after the category alignment."""
    return _flip(flip) @ _flip(config.alignment)
