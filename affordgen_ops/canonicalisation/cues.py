"""Category-specific geometric cues that score a candidate canonical orientation.

A candidate is a rotation ``R`` (rows: canonical x, y, z in raw coordinates). Each cue looks at the
surface samples as they would sit in that orientation and returns a number in about [-1, 1] that is
high when the orientation obeys one convention of the category (``conventions.CANONICAL_DIRECTION``):
a flat base on z = 0, a mug's opening at the top, its handle at +x, a teapot's handle loop at -x, a
knife's thick handle at -x and thin edge at -y, a shoe's low toe at +x. A category's score is a
weighted sum of its cues; the weights say how much each cue is trusted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from affordgen_ops.canonicalisation.geometry import SurfaceSample, revolution_axis, silhouette_holes

#: Height bins of the radial profile of a body of revolution.
_PROFILE_BINS = 16
#: Samples the symmetry axis of each candidate "up" is fitted to (a subset: it is fitted many times).
_AXIS_SAMPLES = 1500
#: Resolution of the silhouettes in which handle openings are looked for.
_SILHOUETTE_PIXELS = 48


@dataclass
class MeshContext:
    """What every candidate of one mesh shares: the samples and the measurements that depend only on "up"."""

    sample: SurfaceSample
    silhouette_points: np.ndarray  #: dense normalised points (samples and vertices) for silhouettes
    shared: dict[tuple[object, ...], dict[str, object]] = field(default_factory=dict)  #: keyed by what they depend on

    def for_up(self, up: np.ndarray) -> dict[str, object]:
        return self.shared.setdefault(tuple(np.round(up, 9)), {})


class Posed:
    """The surface samples as they sit in one candidate orientation (rows of ``rotation``: canonical x, y, z)."""

    def __init__(self, context: MeshContext, rotation: np.ndarray) -> None:
        self.context = context
        self.rotation = rotation
        self.sample = context.sample
        self._up = context.for_up(rotation[2])

    @cached_property
    def q(self) -> np.ndarray:
        return self.sample.points @ self.rotation.T

    @cached_property
    def n(self) -> np.ndarray:
        return self.sample.normals @ self.rotation.T

    def _shared(self, name: str, compute: Callable[[], object]) -> object:
        if name not in self._up:
            self._up[name] = compute()
        return self._up[name]

    @property
    def height(self) -> np.ndarray:
        """Height of each sample from the lowest one, as a fraction of the total height (same for any yaw)."""
        def compute() -> np.ndarray:
            z = self.q[:, 2]
            return (z - z.min()) / max(float(np.ptp(z)), 1e-9)
        return self._shared("height", compute)  # type: ignore[return-value]

    def _axis_raw(self) -> tuple[np.ndarray, float]:
        """A point (normalised raw coordinates) on the best symmetry axis parallel to up, and its residual."""
        def compute() -> tuple[np.ndarray, float]:
            up = self.rotation[2]
            normals, points = self.sample.normals, self.sample.points
            informative = np.linalg.norm(np.cross(normals, up), axis=1) > 0.3
            if informative.mean() < 0.15:
                centre = np.median(points, axis=0)
                return centre - np.dot(centre, up) * up, np.inf
            pick = np.flatnonzero(informative)[:: max(1, int(informative.sum()) // _AXIS_SAMPLES)]
            _, point, rms = revolution_axis(points[pick], normals[pick], direction=up)
            return point, rms
        return self._shared("axis", compute)  # type: ignore[return-value]

    @property
    def axis_xy(self) -> tuple[np.ndarray, float]:
        """Position (canonical x, y) of the best symmetry axis parallel to z and its trimmed RMS residual."""
        point, rms = self._axis_raw()
        return (self.rotation @ point)[:2], rms

    @property
    def radial(self) -> np.ndarray:
        """Distance of each sample from the symmetry axis."""
        return self._shared(  # type: ignore[return-value]
            "radial", lambda: np.linalg.norm(self.q[:, :2] - self.axis_xy[0], axis=1))

    @property
    def body_radius(self) -> np.ndarray:
        """Median distance from the axis in each sample's height bin (the body, not a handle or spout)."""
        def compute() -> np.ndarray:
            bins = np.minimum((self.height * _PROFILE_BINS).astype(int), _PROFILE_BINS - 1)
            radius = np.full(_PROFILE_BINS, np.nan)
            for b in range(_PROFILE_BINS):
                inside = bins == b
                if inside.sum() >= 8:
                    radius[b] = np.median(self.radial[inside])
            return _fill_nan(radius)[bins]
        return self._shared("body_radius", compute)  # type: ignore[return-value]

    @property
    def protrusion(self) -> np.ndarray:
        """Samples well outside the body of revolution: a handle, a spout."""
        return self._shared(  # type: ignore[return-value]
            "protrusion", lambda: self.radial > 1.2 * self.body_radius + 0.05)

    @cached_property
    def side_holes(self) -> np.ndarray:
        """Canonical (x, z) of the openings in the silhouette seen along y (a handle's loop).

        Candidates that share the viewing line (their y axis up to sign) share the silhouette, so
        the openings are kept as raw-frame points and only re-expressed per candidate.
        """
        y = self.rotation[1] * (1.0 if _first_nonzero(self.rotation[1]) > 0 else -1.0)
        key = ("holes", *np.round(y, 9), *np.round(self.rotation[2], 9))
        holes_raw = self.context.shared.setdefault(key, {}).get("points")  # type: ignore[arg-type]
        if holes_raw is None:
            projected = self.context.silhouette_points @ self.rotation[[0, 2]].T
            holes, grid, _ = silhouette_holes(projected, resolution=_SILHOUETTE_PIXELS)
            holes_raw = grid[holes] @ self.rotation[[0, 2]]
            self.context.shared[key]["points"] = holes_raw  # type: ignore[index]
        return holes_raw @ self.rotation[[0, 2]].T


def _first_nonzero(vector: np.ndarray) -> float:
    return float(vector[np.flatnonzero(np.abs(vector) > 1e-9)[0]])


def _fill_nan(values: np.ndarray) -> np.ndarray:
    good = np.isfinite(values)
    if not good.any():
        return np.ones_like(values)
    index = np.arange(len(values))
    return np.interp(index, index[good], values[good])


# ----------------------------------------------------------------------------------------------
# Generic cues
# ----------------------------------------------------------------------------------------------


def flat_base(p: Posed) -> float:
    """+1 when a flat face lies at the bottom and none at the top, -1 for the reverse."""
    flat = np.abs(p.n[:, 2]) > 0.95
    bottom = float(np.mean(flat & (p.height < 0.02)))
    top = float(np.mean(flat & (p.height > 0.98)))
    return (bottom - top) / (bottom + top + 0.02)


def revolution(p: Posed) -> float:
    """Near 1 when the body is a surface of revolution about a vertical axis."""
    rms = p.axis_xy[1]
    return float(np.exp(-rms / 0.08)) * 2.0 - 1.0


def opening_up(p: Posed) -> float:
    """+1 when the surface near the axis is all at the bottom (a cup's floor, open top), -1 when at the top."""
    inner = p.radial < 0.5 * p.body_radius
    if inner.sum() < 10:
        return 0.0
    return float(1.0 - 2.0 * np.mean(p.height[inner]))


def protrusion_vector(p: Posed) -> tuple[np.ndarray, float]:
    """Mean horizontal offset of the protruding samples from the axis, and their share of the surface."""
    mask = p.protrusion
    share = float(mask.mean())
    if mask.sum() < 5:
        return np.zeros(2), share
    return (p.q[mask, :2] - p.axis_xy[0]).mean(axis=0), share


def handle_toward_x(p: Posed) -> float:
    """cos of the angle between +x and the direction of the protruding mass (a mug's handle)."""
    vector, share = protrusion_vector(p)
    length = float(np.linalg.norm(vector))
    if length < 1e-9:
        return 0.0
    return float(vector[0] / length) * min(1.0, share / 0.02)


def protrusions_along_x(p: Posed) -> float:
    """+1 when the protruding mass (spout and handle) lies along the x axis, -1 along y."""
    mask = p.protrusion
    if mask.sum() < 10:
        return 0.0
    rel = p.q[mask, :2] - p.axis_xy[0]
    return float((np.sum(rel[:, 0] ** 2) - np.sum(rel[:, 1] ** 2)) / np.sum(rel**2))


def loop_side(p: Posed) -> float:
    """+1 when an opening seen from the side (a handle's loop) lies at +x of the axis, -1 at -x, 0 if none."""
    holes = p.side_holes
    if len(holes) == 0:
        return 0.0
    offset = holes[:, 0] - p.axis_xy[0][0]
    strength = min(1.0, len(holes) / 12.0)
    return float(np.tanh(np.mean(offset) / 0.1)) * strength


def loop_above(p: Posed) -> float:
    """+1 when the openings seen from the front (a bag's handle) lie in the upper half, -1 in the lower."""
    holes = p.side_holes
    if len(holes) == 0:
        return 0.0
    z = p.q[:, 2]
    mid = 0.5 * (z.min() + z.max())
    return float(np.tanh((np.mean(holes[:, 1]) - mid) / 0.1)) * min(1.0, len(holes) / 12.0)


def narrow_top(p: Posed) -> float:
    """+1 when the top is narrower than the bottom (a lid knob over a broad base)."""
    r_bottom = np.median(p.radial[p.height < 0.08]) if (p.height < 0.08).sum() > 5 else 0.0
    r_top = np.median(p.radial[p.height > 0.92]) if (p.height > 0.92).sum() > 5 else 0.0
    return float((r_bottom - r_top) / (r_bottom + r_top + 1e-9))


def extent_order(p: Posed, order: tuple[int, int, int]) -> float:
    """+1 when the spreads along the axes decrease in ``order`` (e.g. x > y > z for a knife)."""
    spread = p.q.std(axis=0)
    a, b, c = (spread[i] for i in order)
    return float(np.clip((a - b) / (a + b) * 4, -1, 1) + np.clip((b - c) / (b + c) * 4, -1, 1)) / 2


def wider_along_x(p: Posed) -> float:
    """+1 when the horizontal spread is larger along x than along y."""
    spread = p.q[:, :2].std(axis=0)
    return float(np.clip((spread[0] - spread[1]) / (spread[0] + spread[1]) * 4, -1, 1))


def _binned(values: np.ndarray, along: np.ndarray, bins: int) -> list[np.ndarray]:
    edges = np.linspace(along.min(), along.max(), bins + 1)
    index = np.clip(np.searchsorted(edges, along, side="right") - 1, 0, bins - 1)
    return [values[index == b] for b in range(bins)]


def _thickness(values: np.ndarray) -> float:
    return float(np.quantile(values, 0.95) - np.quantile(values, 0.05)) if len(values) >= 6 else np.nan


def thin_blade_at_plus_x(p: Posed) -> float:
    """+1 when the +x half is thinner along z than the -x half (a blade beside a thick handle)."""
    x = p.q[:, 0]
    mid = 0.5 * (x.min() + x.max())
    t_minus = np.nanmean([_thickness(v) for v in _binned(p.q[x < mid, 2], x[x < mid], 8)])
    t_plus = np.nanmean([_thickness(v) for v in _binned(p.q[x >= mid, 2], x[x >= mid], 8)])
    if not (np.isfinite(t_minus) and np.isfinite(t_plus)):
        return 0.0
    return float(np.tanh(3 * (t_minus - t_plus) / (t_minus + t_plus + 1e-9)))


def edge_toward_minus_y(p: Posed) -> float:
    """+1 when the blade's -y side is its cutting edge: thinner than the +y spine and reaching past the handle."""
    q = p.q
    x = q[:, 0]
    mid = 0.5 * (x.min() + x.max())
    blade = q[x >= mid]
    handle = q[x < mid]
    if len(blade) < 30 or len(handle) < 10:
        return 0.0
    thin = []
    for chunk in _binned(blade, blade[:, 0], 6):
        if len(chunk) < 20:
            continue
        lo, hi = np.quantile(chunk[:, 1], [0.2, 0.8])
        t_low, t_high = _thickness(chunk[chunk[:, 1] <= lo, 2]), _thickness(chunk[chunk[:, 1] >= hi, 2])
        if np.isfinite(t_low) and np.isfinite(t_high):
            thin.append((t_high - t_low) / (t_high + t_low + 1e-9))
    thinness = float(np.tanh(3 * np.mean(thin))) if thin else 0.0
    centre = float(np.median(handle[:, 1]))
    below = centre - float(np.quantile(blade[:, 1], 0.02))
    above = float(np.quantile(blade[:, 1], 0.98)) - centre
    reach = float(np.tanh(2 * (below - above) / (below + above + 1e-9)))
    return 0.5 * thinness + 0.5 * reach


def low_toe_at_plus_x(p: Posed) -> float:
    """+1 when the +x end is lower than the -x end (a shoe's toe in front of its heel counter)."""
    q = p.q
    x = q[:, 0]
    span = max(float(np.ptp(x)), 1e-9)
    rel = (x - x.min()) / span
    front, back = q[rel > 0.75, 2], q[rel < 0.25, 2]
    if len(front) < 5 or len(back) < 5:
        return 0.0
    height = max(float(np.ptp(q[:, 2])), 1e-9)
    top_front, top_back = np.quantile(front, 0.98), np.quantile(back, 0.98)
    return float(np.tanh(3 * (top_back - top_front) / height))


def mass_low(p: Posed) -> float:
    """+1 when most of the surface lies in the lower half (a bag's body under its handle)."""
    return float(np.clip(2.0 * (0.5 - np.mean(p.height)) * 3, -1, 1))


# ----------------------------------------------------------------------------------------------
# Category scores
# ----------------------------------------------------------------------------------------------

Cue = Callable[[Posed], float]
#: A category's cues: (name, weight, cue). The weight says how much the cue is trusted.
CategoryCues = tuple[tuple[str, float, Cue], ...]


def _kx(p: Posed) -> float:
    return extent_order(p, (0, 1, 2))


def _handle_loop_at_minus_x(p: Posed) -> float:
    return -loop_side(p)


_FLAT_TOOL: CategoryCues = (
    ("extent_order", 3.0, _kx),
    ("thin_blade_at_plus_x", 1.5, thin_blade_at_plus_x),
    ("edge_toward_minus_y", 1.0, edge_toward_minus_y),
)

CATEGORY_CUES: dict[str, CategoryCues] = {
    "mug": (("revolution", 2.0, revolution), ("opening_up", 2.0, opening_up), ("flat_base", 1.0, flat_base),
            ("handle_toward_x", 1.5, handle_toward_x), ("loop_side", 1.0, loop_side)),
    "teapot": (("revolution", 2.0, revolution), ("flat_base", 1.5, flat_base), ("narrow_top", 1.0, narrow_top),
               ("protrusions_along_x", 1.0, protrusions_along_x),
               ("handle_loop_at_minus_x", 2.0, _handle_loop_at_minus_x)),
    "knife": _FLAT_TOOL,
    "saw": _FLAT_TOOL,
    "handbag": (("flat_base", 1.5, flat_base), ("wider_along_x", 1.0, wider_along_x), ("mass_low", 0.5, mass_low),
                ("loop_above", 1.5, loop_above)),
    "shoe": (("flat_base", 1.5, flat_base), ("wider_along_x", 1.0, wider_along_x),
             ("low_toe_at_plus_x", 1.5, low_toe_at_plus_x)),
}

#: For categories without cues of their own: a flat base at the bottom, the long axis along x.
GENERIC_CUES: CategoryCues = (("flat_base", 1.5, flat_base), ("wider_along_x", 1.0, wider_along_x))


def score(p: Posed, cues: CategoryCues) -> tuple[float, dict[str, float]]:
    """Weighted sum of a category's cues for one posed candidate, and each cue's value."""
    terms = {}
    total = 0.0
    for name, weight, cue in cues:
        value = float(cue(p))
        terms[name] = round(value, 4)
        total += weight * value
    return total, terms
