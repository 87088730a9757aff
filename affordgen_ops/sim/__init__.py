"""ManiSkill3 environments of the seven AffordGen tasks, one module per task.

``make_env("mug-hang", object_asset=...)`` builds a task on any mesh of its category; importing this
package registers every environment id of ``conventions.TASKS`` with ManiSkill (and gymnasium), so
``gym.make("AffordGen-MugHang-v1", ...)`` works too. See ``scene.py`` for the options every task takes.
"""

from __future__ import annotations

import importlib
from typing import Any

from affordgen_ops.conventions import TASKS
from affordgen_ops.errors import AffordGenError

#: The module of each task, by the name a user types.
TASK_MODULES: dict[str, str] = {name: "affordgen_ops.sim." + name.replace("-", "_") for name in TASKS}


def register_all() -> None:
    """Import every task module (registration happens at import)."""
    for module in TASK_MODULES.values():
        importlib.import_module(module)


def make_env(task: str, object_asset=None, obs_mode: str = "state", **kwargs: Any):
    """Create ``task``'s environment: CPU physics, joint-position control, rendering on the Vulkan device.

    Without a GPU the Vulkan device is the software one (``scripts/env.sh``); with one, its own driver.
    """
    import gymnasium as gym

    if task not in TASKS:
        raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    register_all()
    kwargs.setdefault("sim_backend", "cpu")
    kwargs.setdefault("render_backend", "gpu" if _has_cuda() else "cpu")
    kwargs.setdefault("control_mode", "pd_joint_pos")
    return gym.make(TASKS[task].env_id, object_asset=object_asset, obs_mode=obs_mode, **kwargs)


def _has_cuda() -> bool:
    import torch

    return bool(torch.cuda.is_available())


__all__ = ["TASK_MODULES", "make_env", "register_all"]
