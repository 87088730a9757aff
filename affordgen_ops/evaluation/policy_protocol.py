"""What the evaluator needs of a policy, and the check that a policy fits the task's environment.

Any object with ``reset()`` and ``act(point_cloud, state)`` is a policy here (``RolloutPolicy``), the
trained DP3 ``affordgen_ops.policy.inference.Policy`` and the ``ReplayPolicy`` alike. Its ``config`` says
what it was trained for; a policy for another task, or whose shapes the environment cannot feed, is
refused in one line before any rollout runs.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from affordgen_ops.errors import AffordGenError

#: What the task environments give and take (pd_joint_pos): 9 joint positions in, 7 joint targets + gripper out.
STATE_DIM = 9
ACTION_DIM = 8


class PolicyMismatchError(AffordGenError):
    """A policy that cannot run in the task's environment (another task, other shapes)."""


@runtime_checkable
class RolloutPolicy(Protocol):
    config: Any  #: task, n_obs_steps, horizon, n_action_steps, state_dim, action_dim, num_points

    def reset(self) -> None:
        """Forget the observation history: a new rollout starts."""

    def act(self, point_cloud: np.ndarray, state: np.ndarray) -> np.ndarray:
        """(Ta, 8) joint targets and gripper command (+1 open, -1 closed) from one observation."""


def check_policy(policy: Any, task: str, num_points: int, where: str = "the checkpoint") -> None:
    """Raise ``PolicyMismatchError`` unless ``policy`` is a ``RolloutPolicy`` for ``task`` with the env's shapes."""
    if not isinstance(policy, RolloutPolicy):
        raise PolicyMismatchError(f"{where}: not a policy (it needs reset() and act(point_cloud, state))")
    config = policy.config
    trained = getattr(config, "task", None)
    if trained is not None and trained != task:
        raise PolicyMismatchError(f"{where}: a policy for {trained}, not {task}")
    expected = {"state_dim": STATE_DIM, "action_dim": ACTION_DIM, "num_points": num_points}
    for name, value in expected.items():
        have = getattr(config, name, value)
        if have and int(have) != value:  # 0 or None: not recorded
            raise PolicyMismatchError(f"{where}: {name} is {have}, the {task} environment has {value}")
