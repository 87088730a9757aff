"""Which meshes a baseline generates on, at how many poses each, from which run seed.

- ``demogen``: one mesh, the source itself (its own canonical mesh and annotated points, turned into the
  target category's frame for a cross-category task), at ``demos`` poses drawn by the same sampler as
  AffordGen's (``trajectories.poses.sample_poses``: a Latin hypercube over the task's whole position and
  yaw range). Its name is the source's key.
- ``cpgen``: ``demos`` stretched copies of the source (``stretch``), one pose each (drawn by the same
  sampler, so uniform over the range), named ``<source key>_stretch_<i>``.

The run seed is ``conventions.baseline_seed(method, seed)``: disjoint from AffordGen's generation seeds and
from evaluation's. The stretch factors of copy ``i`` depend on the run seed and ``i`` only.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from affordgen_ops.baselines import BASELINE_METHODS
from affordgen_ops.baselines.stretch import CPGEN_BETA, StretchRange, draw_factors, stretch_range
from affordgen_ops.canonical_store import RECORD_FILE
from affordgen_ops.conventions import baseline_seed
from affordgen_ops.errors import AffordGenError


@dataclass(frozen=True)
class PlannedMesh:
    """One mesh of a plan: its name, its stretch (ones for the source itself) and its number of poses."""

    name: str
    factors: tuple[float, float, float]
    poses: int


@dataclass(frozen=True)
class BaselinePlan:
    method: str
    task: str
    seed: int  #: the user's seed
    run_seed: int  #: what generation draws from (``conventions.baseline_seed``)
    meshes: list[PlannedMesh]
    stretch: StretchRange | None = None
    reference_meshes: list[str] = field(default_factory=list)  #: the boxes the stretch range spans

    @property
    def attempts(self) -> int:
        return sum(m.poses for m in self.meshes)

    def to_json(self) -> dict:
        return {"method": self.method, "task": self.task, "seed": self.seed, "run_seed": self.run_seed,
                "attempts": self.attempts, "stretch": self.stretch.to_json() if self.stretch else None,
                "stretch_beta": CPGEN_BETA if self.stretch else None, "reference_meshes": self.reference_meshes,
                "meshes": [{"name": m.name, "factors": list(m.factors), "poses": m.poses} for m in self.meshes]}


def check_method(method: str) -> None:
    if method not in BASELINE_METHODS:
        raise AffordGenError(f"unknown baseline method {method!r} (expected one of {', '.join(BASELINE_METHODS)})")


def category_boxes(canonical_dir: Path) -> dict[str, tuple[float, float, float]]:
    """The canonical box extents of every canonical mesh under ``canonical_dir`` (``<storage>/canonical_meshes/
    <category>``), by key: both splits, since only their boxes are used."""
    return canonical_boxes(p.parent for p in sorted(Path(canonical_dir).glob(f"*/{RECORD_FILE}")))


def canonical_boxes(folders: Iterable[Path]) -> dict[str, tuple[float, float, float]]:
    """The canonical box extents of the given canonical mesh folders (each one partition's, as a shared
    storage root's reader fetches them), by key; a folder without a record is skipped."""
    boxes = {}
    for record_path in (Path(f) / RECORD_FILE for f in folders):
        if not record_path.is_file():
            continue
        try:
            record = json.loads(record_path.read_text())
            boxes[str(record["key"])] = tuple(float(e) for e in record["extents_m"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise AffordGenError(f"{record_path}: unreadable canonical record ({exc})") from None
    return boxes


def make_plan(method: str, task: str, source_key: str, demos: int, seed: int,
              source_extents_m: np.ndarray | None = None,
              reference_boxes: dict[str, tuple[float, float, float]] | None = None) -> BaselinePlan:
    """The plan of ``method``: ``demos`` attempts, on the source (demogen) or on as many stretched copies (cpgen,
    which needs the source's box and the reference boxes)."""
    check_method(method)
    if demos < 1:
        raise AffordGenError(f"{task}/{method}: the number of demonstrations must be at least 1, not {demos}")
    try:
        run_seed = baseline_seed(method, seed)
    except ValueError as exc:
        raise AffordGenError(f"{task}/{method}: {exc}") from None
    if method == "demogen":
        return BaselinePlan(method, task, seed, run_seed, [PlannedMesh(source_key, (1.0, 1.0, 1.0), demos)])
    if not reference_boxes:
        raise AffordGenError(f"{task}/cpgen: no canonical meshes of the task's category to take the stretch range "
                             "from (materialise its canonical_meshes first)")
    bounds = stretch_range(source_extents_m, reference_boxes.values())
    meshes = [PlannedMesh(f"{source_key}_stretch_{i:04d}", tuple(map(float, draw_factors(bounds, run_seed, i))), 1)
              for i in range(demos)]
    return BaselinePlan(method, task, seed, run_seed, meshes, bounds, sorted(reference_boxes))
