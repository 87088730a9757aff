"""Evaluation start poses and seeds, disjoint from generation's (``conventions.evaluation_seed``).

A rollout's start pose is drawn uniformly in the task's own start regions (``AffordGenEnv.sample_poses``:
the paper's position box and yaw interval, ``conventions.TaskSpec.pose_range``; two shoes kept apart) by a
generator seeded from the evaluation run seed, the mesh and the rollout's index under the tag
"evaluation", so no pose or simulator seed coincides with one generation drew.
"""

from __future__ import annotations

import numpy as np

from affordgen_ops.conventions import is_evaluation_seed
from affordgen_ops.errors import AffordGenError
from affordgen_ops.trajectories.poses import stable_seed


def _check(run_seed: int) -> None:
    if not is_evaluation_seed(run_seed):
        raise AffordGenError(f"seed {run_seed} is a generation seed: evaluate with conventions.evaluation_seed(S)")


def rollout_seed(run_seed: int, mesh: str, index: int) -> int:
    """The simulator seed of rollout ``index`` on ``mesh``."""
    _check(run_seed)
    return stable_seed("evaluation", "episode", run_seed, mesh, index)


def evaluation_pose(env, run_seed: int, mesh: str, index: int) -> list:
    """Rollout ``index``'s start poses (one ``TablePose`` per object) in the task's regions."""
    _check(run_seed)
    rng = np.random.RandomState(stable_seed("evaluation", "pose", run_seed, mesh, index))
    return list(env.unwrapped.sample_poses(rng))
