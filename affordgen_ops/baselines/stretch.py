"""CPGen-style stretching: per-axis scale factors whose boxes span the category's boxes, drawn per copy.

The paper sets CPGen's rescaling "such that the bounding box of the original mesh could cover the bounding
box of the test meshes". Here that rule is made exact per axis: over a set of reference boxes (the
canonical boxes of the task category's library meshes, both splits -- only their boxes are used, never
their success), the factor on axis ``a`` ranges from ``min extent_a / source extent_a`` to
``max extent_a / source extent_a``, so the stretched copies' boxes run from the smallest reference box to
the largest on every axis. Each copy draws its three factors independently from that range with CPGen's
own biased sampling (a Beta(0.7, 0.7), which favours the ends), seeded by the run seed and the copy's index
alone: copy ``i`` is the same whatever the number of copies.

The stretch is about the canonical origin, so a canonical mesh stays canonical (its footprint centred on
the origin, resting on z = 0), and it is linear: its keypoints move exactly as the surface does, and a
convex hull of the mesh's decomposition stays convex.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from affordgen_ops.errors import AffordGenError
from affordgen_ops.trajectories.poses import stable_seed

#: CPGen's default biased sampling of its scale (alpha = beta = 0.7).
CPGEN_BETA = 0.7


@dataclass(frozen=True)
class StretchRange:
    """Per-axis factor bounds (x, y, z) and the boxes they came from."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]
    source_extents_m: tuple[float, float, float]
    reference_count: int

    def to_json(self) -> dict:
        return {"low": list(self.low), "high": list(self.high), "source_extents_m": list(self.source_extents_m),
                "reference_count": self.reference_count}


def stretch_range(source_extents_m: Iterable[float], reference_extents_m: Iterable[Iterable[float]]) -> StretchRange:
    """The factors that carry the source's box onto the smallest and the largest reference extent, per axis."""
    source = np.asarray(list(source_extents_m), dtype=float)
    refs = np.asarray([list(e) for e in reference_extents_m], dtype=float)
    if source.shape != (3,) or not np.all(source > 0):
        raise AffordGenError(f"the source box's extents must be three positive lengths, not {source.tolist()}")
    if refs.ndim != 2 or refs.shape[0] == 0 or refs.shape[1] != 3:
        raise AffordGenError("no reference boxes to take the stretch range from")
    if not np.all(np.isfinite(refs)) or not np.all(refs > 0):
        raise AffordGenError("every reference box needs three positive extents")
    low, high = refs.min(axis=0) / source, refs.max(axis=0) / source
    return StretchRange(tuple(map(float, low)), tuple(map(float, high)), tuple(map(float, source)), len(refs))


def draw_factors(bounds: StretchRange, seed: int, index: int, beta: float = CPGEN_BETA) -> np.ndarray:
    """Copy ``index``'s three factors: each ``low + (high - low) * Beta(beta, beta)``, seeded by (seed, index)."""
    rng = np.random.default_rng(stable_seed("cpgen-stretch", seed, index))
    unit = rng.beta(beta, beta, size=3)
    low, high = np.asarray(bounds.low), np.asarray(bounds.high)
    return low + (high - low) * unit


def stretch_matrix(factors: Iterable[float]) -> np.ndarray:
    """The 4x4 of a stretch about the canonical origin by ``factors`` (x, y, z)."""
    f = np.asarray(list(factors), dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)) or not np.all(f > 0):
        raise AffordGenError(f"stretch factors must be three positive numbers, not {f.tolist()}")
    return np.diag([*f, 1.0])
