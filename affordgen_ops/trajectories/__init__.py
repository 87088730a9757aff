"""Demonstration generation: keypoint-constrained replay, planned transitions, simulation checks.

Modules, in the order a trajectory is made: ``source`` (the source demonstration's segments and frames),
``replay`` (the paper's formulas), ``poses`` (the new poses), ``plan`` (IK, transitions, timing),
``arm`` (the planner with the grasped object kept off the arm), ``simcheck`` (the run in the simulator,
closed loop), ``store`` (the parquet), ``generate`` (one mesh, end to end: ``generate_for_mesh``) and
``targets`` (sources, canonical meshes and keypoints for the command line and the benchmark).

The names below are imported on first use, so that ``trajectories.replay`` stays free of the simulator.
"""

from __future__ import annotations

import importlib
from typing import Any

#: The modules generation runs: their source hash (``versioning.code_version``) is the parquet's "version"
#: and, with the asset's own module, the Dagster asset's code version. Nothing to bump by hand. (Here and not
#: in ``generate``, so that the asset definitions read it without importing the simulator.)
GENERATION_MODULES = ("affordgen_ops.trajectories",)

_EXPORTS = {
    "generate_for_mesh": "generate",
    "GenerationConfig": "generate",
    "GenerationSession": "generate",
    "GenerationSummary": "generate",
    "EpisodeOutcome": "generate",
    "PlanConfig": "plan",
    "read_trajectories": "store",
    "read_episodes": "store",
    "read_metadata": "store",
    "keypoints_from_correspondence": "targets",
    "record_source_demo": "source",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["GENERATION_MODULES", *sorted(_EXPORTS)]
