"""Closed-loop evaluation of a policy in a task's environment (paper, "Evaluation"; issue 14).

One module per concept: ``policy_protocol`` (what a policy must offer, checked against the task),
``replay_policy`` (a recorded demonstration replayed open-loop: a real policy for tests and baselines),
``policies`` (loading a checkpoint or a replay by a picklable ``PolicySource``), ``meshes`` (a mesh file
as the simulator takes it, with or without ground-truth keypoints), ``observation`` (the training path:
front camera, crop, farthest point sampling), ``limits`` (step limits, workspace, success hold),
``poses`` (evaluation poses and seeds, disjoint from generation's), ``rollout`` (one rollout),
``recording`` (its MCAP), ``stats`` (Wilson intervals), ``table`` (per-mesh rollout tables and the
summary), ``parallel`` (rollouts across processes).

The names below load their module on first use (PEP 562): importing one light module of the package
(``chart``, for the reports) must not pull in the simulator, as the Dagster definitions import it.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Each public name and the module of the package that defines it.
_EXPORTS = {
    "STEP_LIMITS": "limits", "SUCCESS_HOLD_STEPS": "limits", "left_workspace": "limits",
    "EvaluationJob": "parallel", "evaluate_policy": "parallel", "plan_jobs": "parallel",
    "PolicySource": "policies", "load_policy": "policies",
    "RolloutPolicy": "policy_protocol", "check_policy": "policy_protocol",
    "ReplayPolicy": "replay_policy",
    "RolloutResult": "rollout", "run_rollout": "rollout",
    "wilson_interval": "stats",
    "EvaluationSummary": "table", "summarise": "table", "write_mesh_table": "table",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value
