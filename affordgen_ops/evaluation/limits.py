"""When a rollout ends: success (held long enough), the task's step limit, or the object out of the workspace.

The step limits are about twice the expert's source demonstrations (20 Hz control: teapot pouring and mug
hanging about 10 s, cutting about 8 s, two shoes about 20 s), so a slow but correct policy is not cut
off and a lost one does not run forever. Hanging must hold its success (released, on the rack alone, at
rest) for half a second, the physical check's "at rest after a settle time"; the others count the
first step their physical verdict passes.
"""

from __future__ import annotations

import numpy as np

#: Control steps (20 Hz) a rollout may take, per task.
STEP_LIMITS: dict[str, int] = {
    "teapot-pour": 600,
    "mug-pour": 600,
    "mug-hang": 1000,
    "handbag-hang": 1000,
    "knife-cut": 600,
    "saw-cut": 600,
    "shoe-organize": 1600,
}
#: Consecutive control steps the physical verdict must pass before a rollout counts as a success.
SUCCESS_HOLD_STEPS: dict[str, int] = {"mug-hang": 10, "handbag-hang": 10}
#: The workspace an object must stay in (world, metres): the camera's crop grown by 10 cm, above the table.
WORKSPACE_LOWER = np.array([-0.75, -0.7, -0.02])
WORKSPACE_UPPER = np.array([0.55, 0.7, 1.0])


def left_workspace(position: np.ndarray) -> bool:
    """Whether an object's origin lies outside the workspace (fallen off the table, thrown away)."""
    p = np.asarray(position, dtype=float)
    return bool(np.any(p < WORKSPACE_LOWER) or np.any(p > WORKSPACE_UPPER))
