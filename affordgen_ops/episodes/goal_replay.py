"""The goal object's points, taken from the source demonstration's own camera cloud (paper, appendix
"Data Generation Details").

The goal is not rendered: its points are the source's, so a real goal keeps its real sensor points.
For a new trajectory of T' steps whose skill segment k spans [t_s'_k, t_e'_k):

- inside skill segment k, step t shows source frame ``t - t_s'_k + t_s_k`` (the source's skill frames
  replayed in order), so the goal's occlusions by the object during the skill stay true;
- outside every skill segment, step t shows source frame ``i``, drawn uniformly from the source's frames
  outside its skill segments.

Choices where the paper is vague (docs/episodes.md):

- **One draw per episode**, not per step: the goal is static in every task, and a new draw per step
  would make its points flicker between source frames with different occlusions. The draw is seeded
  by the run's seed and the episode's seed, so the same episode gets the same frame. Only source frames
  that show goal points are drawn from.
- **Clamping**: where the new skill segment is longer than the source's (retimed to the joint limits,
  and followed by the settling hold), its extra steps keep showing the source's last skill frame.
- **Moving the points**: the source frame's goal points are moved by ``G'(t) G(i)^-1`` (the goal's
  pose in the new trajectory at t times the inverse of its pose in the source frame i).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from affordgen_ops.episodes.poses import pose_matrix
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.camera import SEGMENT_GOAL

Span = tuple[int, int]  #: half-open [start, end) control steps


def source_frame_indices(
    num_steps: int,
    skill_spans: Sequence[Span],
    source_skill_spans: Sequence[Span],
    source_num_steps: int,
    rng: np.random.Generator,
    drawable: np.ndarray | None = None,
) -> np.ndarray:
    """(num_steps,) source frame shown at each step of the new trajectory (see the module docstring).

    ``drawable`` (source_num_steps,) bool marks the source frames that may be drawn for the steps outside
    the skill segments (those that show the goal); default all.
    """
    if len(skill_spans) != len(source_skill_spans):
        raise AffordGenError(f"the trajectory has {len(skill_spans)} skill segment(s), its source "
                             f"demonstration {len(source_skill_spans)}")
    outside = np.ones(source_num_steps, dtype=bool)
    for start, end in source_skill_spans:
        outside[max(start, 0):min(end, source_num_steps)] = False
    if drawable is not None:
        outside &= np.asarray(drawable, dtype=bool)
    candidates = np.flatnonzero(outside)
    if len(candidates) == 0:
        raise AffordGenError("the source demonstration has no frame outside its skill segment that shows the goal")
    out = np.full(num_steps, int(candidates[rng.integers(len(candidates))]), dtype=np.int64)
    for (start, end), (src_start, src_end) in zip(skill_spans, source_skill_spans, strict=True):
        t = np.arange(max(start, 0), min(end, num_steps))
        out[t] = np.minimum(t - start + src_start, min(src_end, source_num_steps) - 1)
    return out


class GoalPoints:
    """The goal points of every source frame, and the source goal's pose per frame."""

    def __init__(self, points: np.ndarray, segments: np.ndarray, goal_pose: np.ndarray, name: str = "source") -> None:
        points = np.asarray(points)
        if points.ndim != 3 or points.shape[1] == 0:
            raise AffordGenError(f"{name}: the source demonstration has no camera cloud")
        mask = np.asarray(segments) == SEGMENT_GOAL
        self.counts = mask.sum(axis=1)
        if not self.counts.any():
            raise AffordGenError(f"{name}: the source demonstration's camera cloud has no goal points")
        self._frames = [points[t][mask[t]].astype(np.float64) for t in range(len(points))]
        self._inverse_poses = [np.linalg.inv(pose_matrix(p[:3], p[3:])) for p in np.asarray(goal_pose, dtype=float)]

    @property
    def num_frames(self) -> int:
        return len(self._frames)

    def at(self, frame: int, goal_pose_now: np.ndarray) -> np.ndarray:
        """Source ``frame``'s goal points moved to the goal's pose ``goal_pose_now`` (p + wxyz), float32."""
        now = pose_matrix(goal_pose_now[:3], goal_pose_now[3:])
        move = now @ self._inverse_poses[frame]
        pts = self._frames[frame]
        return (pts @ move[:3, :3].T + move[:3, 3]).astype(np.float32)
