"""Metric scale of a mesh that arrives in unknown units.

The unit is the one among metres, decimetres, centimetres, millimetres and inches that puts the
canonical bounding-box diagonal inside the category's plausible size range (closest to the range's
nominal size in log space when several do). When none does, or the mesh is visibly a normalised
generative-model output (its bounding box spans exactly [-1, 1] on its longest side), the unit is
unknowable and the mesh is scaled to the nominal size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from affordgen_ops.conventions import SizeRange

#: Candidate units and their length in metres.
UNITS: tuple[tuple[str, float], ...] = (
    ("m", 1.0),
    ("dm", 0.1),
    ("cm", 0.01),
    ("mm", 0.001),
    ("in", 0.0254),
)
#: ``unit`` reported when the mesh was scaled to the category's nominal size.
NOMINAL = "nominal"


@dataclass(frozen=True)
class UnitChoice:
    unit: str  #: one of ``UNITS`` names, or ``NOMINAL``
    scale: float  #: metres per raw unit
    diagonal_m: float  #: canonical bounding-box diagonal after scaling


def looks_unit_box(raw_vertices: np.ndarray, tol: float = 0.005) -> bool:
    """True when the raw bounding box spans [-1, 1] on its longest axis and is centred on the origin.

    That is how generative models (and ``style="unit_box"`` test meshes) normalise their output; a
    physical unit would make such a box a coincidence.
    """
    lo, hi = raw_vertices.min(axis=0), raw_vertices.max(axis=0)
    longest = float(np.max(hi - lo))
    centred = bool(np.all(np.abs(hi + lo) <= 2 * tol * longest))
    return abs(longest - 2.0) <= 2.0 * tol and centred


def pick_unit(diagonal_raw: float, size: SizeRange, units: tuple[tuple[str, float], ...] = UNITS,
              force_nominal: bool = False) -> UnitChoice:
    """The unit that makes ``diagonal_raw`` (canonical bbox diagonal in raw units) a plausible size."""
    if diagonal_raw <= 0 or not math.isfinite(diagonal_raw):
        raise ValueError(f"bounding-box diagonal must be positive, got {diagonal_raw}")
    nominal = size.nominal_m
    if not force_nominal:
        fits = [(abs(math.log(diagonal_raw * metres / nominal)), name, metres)
                for name, metres in units if size.contains(diagonal_raw * metres)]
        if fits:
            _, name, metres = min(fits)
            return UnitChoice(name, metres, diagonal_raw * metres)
    return UnitChoice(NOMINAL, nominal / diagonal_raw, nominal)
