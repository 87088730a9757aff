"""Procedural, watertight meshes with ground-truth keypoints: one generator family per category.

The mesh library needs many visibly different instances of each category, each with the named
keypoints of ``conventions.KEYPOINTS`` known exactly, so that correspondence can be scored against
truth and trajectories transferred. Each family lives in its own module and exposes a parameter
dataclass (``sample(rng)`` draws one instance; any combination of values inside the sampled ranges
builds) and ``build(params)``, which returns one manifold3d solid and its keypoints. ``generate``
puts the result in the category's canonical frame (``conventions.CANONICAL_DIRECTION``: z up,
resting on z = 0, footprint centred on x = y = 0, metres) and checks that it is a single watertight
body.

Writing files in a random raw pose, with sidecars, is ``affordgen_ops.meshes.library``'s job.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from manifold3d import Manifold

from affordgen_ops.conventions import CATEGORIES, KEYPOINTS
from affordgen_ops.errors import AffordGenError
from affordgen_ops.meshes.generators import (
    cup,
    food_block,
    handbag,
    knife,
    mug,
    mug_rack,
    saw,
    shoe,
    shoe_rack,
    teapot,
)
from affordgen_ops.meshes.generators.solids import SolidError, drop_debris, to_trimesh

ParamValue = float | int | str


class GeneratorError(AffordGenError):
    """A generation request that cannot be met: an unknown category, parameter or value, or (a bug to
    report with its category and seed) a mesh that failed its watertight/single-body checks."""


@dataclass(frozen=True)
class Family:
    """One generator family: its parameter type and its builder (solid, keypoints before canonical placement)."""

    category: str
    params_type: type
    build: Callable[[Any], tuple[Manifold, dict[str, np.ndarray]]]
    choices: Mapping[str, tuple[str, ...]]  #: allowed values of the string parameters


@dataclass
class GeneratedMesh:
    """One generated instance in its category's canonical frame, with keypoints in the same frame."""

    category: str
    seed: int
    mesh: trimesh.Trimesh
    keypoints: dict[str, np.ndarray]
    params: dict[str, ParamValue]


#: The registry: category -> family.
FAMILIES: dict[str, Family] = {
    module.CATEGORY: Family(module.CATEGORY, module.Params, module.build, module.CHOICES)
    for module in (teapot, mug, knife, saw, handbag, shoe, cup, mug_rack, food_block, shoe_rack)
}
assert tuple(sorted(FAMILIES)) == tuple(sorted(CATEGORIES)), "one family per category"


def sample_params(category: str, seed: int, overrides: Mapping[str, ParamValue] | None = None) -> Any:
    """The parameter dataclass a seed draws (numpy Generator seeded from the seed only), with overrides."""
    family = _family(category)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise GeneratorError(f"{category}: seed must be a non-negative integer, got {seed!r}")
    params = family.params_type.sample(np.random.default_rng(int(seed)))
    if overrides:
        unknown = set(overrides) - {f.name for f in dataclasses.fields(params)}
        if unknown:
            raise GeneratorError(f"{category}: unknown parameter(s) {', '.join(sorted(unknown))}")
        params = dataclasses.replace(params, **dict(overrides))
    return params


def generate(category: str, seed: int, overrides: Mapping[str, ParamValue] | None = None) -> GeneratedMesh:
    """Generate one instance of ``category`` from ``seed`` (same seed, same mesh), in the canonical frame.

    ``overrides`` replaces sampled parameters by name, e.g. ``{"side": "right"}`` for the other shoe
    of a pair.
    """
    return generate_from_params(category, sample_params(category, seed, overrides), seed=seed)


def generate_from_params(category: str, params: Any, seed: int = -1) -> GeneratedMesh:
    """Build an instance from explicit parameters (a family's ``Params``, or a sidecar's ``params``
    mapping), placed in the canonical frame and checked."""
    family = _family(category)
    if isinstance(params, Mapping):
        try:
            params = family.params_type(**dict(params))
        except TypeError as exc:
            raise GeneratorError(f"{category}: parameters do not match the family ({exc})") from None
    for name, allowed in family.choices.items():
        value = getattr(params, name)
        if value not in allowed:
            raise GeneratorError(f"{category}: {name} must be one of {', '.join(allowed)}, got {value!r}")
    try:
        solid, keypoints = family.build(params)
        solid = drop_debris(solid)
    except SolidError as exc:
        raise GeneratorError(f"{category} seed {seed}: {exc}") from exc
    mesh = to_trimesh(solid)
    lo, hi = mesh.bounds
    offset = np.array([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    mesh.apply_translation(offset)
    placed = {name: np.asarray(keypoints[name], dtype=float) + offset for name in KEYPOINTS[category]}
    _check_mesh(category, seed, mesh, len(solid.decompose()))
    return GeneratedMesh(category=category, seed=int(seed), mesh=mesh, keypoints=placed, params=_plain(params))


def _family(category: str) -> Family:
    try:
        return FAMILIES[category]
    except KeyError:
        raise GeneratorError(f"unknown category {category!r} (expected one of {', '.join(CATEGORIES)})") from None


def _check_mesh(category: str, seed: int, mesh: trimesh.Trimesh, bodies: int) -> None:
    problems = []
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_volume:
        problems.append("not a volume")
    if bodies != 1:
        problems.append(f"{bodies} bodies")
    if problems:
        raise GeneratorError(f"{category} seed {seed}: generated mesh is {', '.join(problems)}")


def _plain(params: Any) -> dict[str, ParamValue]:
    out: dict[str, ParamValue] = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if isinstance(value, bool | np.bool_ | int | np.integer):
            out[f.name] = int(value)
        elif isinstance(value, float | np.floating):
            out[f.name] = float(value)
        else:
            out[f.name] = str(value)
    return out


__all__ = [
    "FAMILIES",
    "Family",
    "GeneratedMesh",
    "GeneratorError",
    "generate",
    "generate_from_params",
    "sample_params",
]
