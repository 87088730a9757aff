"""A recorded demonstration's actions replayed open-loop: a real policy with no network.

It implements ``RolloutPolicy`` (it ignores what it observes), so the evaluator's whole path -- camera,
rollout, physical verdict, recording, tables -- runs without a trained checkpoint: replayed on its own
mesh at its own start pose a successful source demonstration must succeed again, which is what the
tests assert. Run anywhere else it is the open-loop baseline.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from affordgen_ops.evaluation.policy_protocol import ACTION_DIM, STATE_DIM


@dataclass(frozen=True)
class ReplayConfig:
    task: str
    n_action_steps: int = 8
    horizon: int = 8
    n_obs_steps: int = 1
    state_dim: int = STATE_DIM
    action_dim: int = ACTION_DIM
    num_points: int | None = None  #: any: the replay does not read the cloud


class ReplayPolicy:
    """Replays ``actions`` (T, 8) in chunks of ``n_action_steps``; the last action repeats once they run out."""

    #: it acts without looking: the rollout need not render the camera for it (a second a frame in software)
    observes = False

    def __init__(self, actions: np.ndarray, task: str, n_action_steps: int = 8,
                 source_poses: list[np.ndarray] | None = None, source_mesh: dict | None = None) -> None:
        self.actions = np.asarray(actions, dtype=np.float32).reshape(-1, ACTION_DIM)
        self.config = ReplayConfig(task, n_action_steps, n_action_steps)
        self.source_poses = source_poses or []  #: 4x4 start pose of each object in the recording
        self.source_mesh = source_mesh or {}  #: the recording's mesh record (path, keypoints, ...)
        self._t = 0

    @classmethod
    def from_demo(cls, path: Path, n_action_steps: int = 8) -> ReplayPolicy:
        from affordgen_ops.demos import read_demo

        demo = read_demo(Path(path))
        poses = [demo.object_matrix(0, i) for i in range(demo.num_objects)]
        return cls(demo.action, demo.task, n_action_steps, poses, dict(demo.mesh))

    def reset(self) -> None:
        self._t = 0

    def act(self, point_cloud: np.ndarray, state: np.ndarray) -> np.ndarray:
        n = self.config.n_action_steps
        idx = np.minimum(np.arange(self._t, self._t + n), len(self.actions) - 1)
        self._t += n
        return self.actions[idx].copy()
