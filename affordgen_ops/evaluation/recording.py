"""A rollout as an MCAP in the episode schema (``affordgen_ops.demos``), with its verdict and mesh.

Every control step's state is recorded by the demonstrations' own ``DemoRecorder``; the point cloud of a
step is the one the policy acted on (rendered once per action chunk, as the rollout observes), so the file
shows what the policy saw without a second render per step. The verdict, its reasons, the mesh and the
start pose go in the demo record's ``extra["evaluation"]``; it opens in Foxglove like any demonstration.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.sim import camera as cam


class RolloutRecorder:
    def __init__(self, env) -> None:
        from affordgen_ops.demos import DemoRecorder

        self.recorder = DemoRecorder(env, point_cloud=False)
        self.points = np.zeros((0, 3), dtype=np.float32)

    def observed(self, points: np.ndarray) -> None:
        self.points = np.asarray(points, dtype=np.float32)

    def __call__(self, env, action: np.ndarray) -> None:
        self.recorder(env, action)
        rows = self.recorder.rows
        rows["points"].append(self.points)
        rows["point_rgb"].append(np.tile(cam.SEGMENT_COLORS[cam.SEGMENT_OTHER], (len(self.points), 1)))
        rows["point_segment"].append(np.zeros(len(self.points), dtype=np.uint8))

    def write(self, path: Path, success: bool, seed: int, evaluation: dict[str, Any]) -> Path:
        from affordgen_ops.demos import write_demo

        demo = self.recorder.demo()
        demo.success = bool(success)
        demo.seed = int(seed) % (1 << 63)
        demo.extra = {**demo.extra, "point_colors": "segment", "evaluation": evaluation}
        return write_demo(demo, Path(path))
