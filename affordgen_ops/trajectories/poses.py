"""Random initial poses ``T'`` of the manipulated object: the task's whole range of position and yaw.

The paper's point over DemoGen is that generated demonstrations vary the object's orientation, not only
its position, so the poses span the task's full start region (``sim.scene.Region``: the position box and
the yaw interval of ``conventions.TASKS[task].pose_range``). A Latin hypercube over (x, y, yaw) spreads
even a handful of poses across the whole range, where independent draws would often bunch up; it is
seeded by the run's seed and the mesh's name, so one mesh's poses never depend on which other meshes
are generated, and the same seed gives the same poses.
"""

from __future__ import annotations

import hashlib

import numpy as np

from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.scene import Region, TablePose


def stable_seed(*parts: object) -> int:
    """A 32-bit seed from any values, the same in every process (Python's ``hash`` of a str is not)."""
    text = "\x1f".join(str(p) for p in parts)
    return int(hashlib.sha256(text.encode("utf-8")).hexdigest()[:8], 16)


def sample_poses(region: Region, count: int, seed: int, mesh: str = "") -> list[TablePose]:
    """``count`` table poses covering ``region`` (Latin hypercube in x, y and yaw)."""
    from scipy.stats import qmc

    if count < 1:
        raise AffordGenError(f"the number of poses must be at least 1, not {count}")
    unit = qmc.LatinHypercube(d=3, seed=stable_seed("poses", seed, mesh)).random(count)
    r = region.pose_range
    x = region.center[0] + (unit[:, 0] - 0.5) * r.x_extent_m
    y = region.center[1] + (unit[:, 1] - 0.5) * r.y_extent_m
    yaw = r.yaw_min_deg + unit[:, 2] * (r.yaw_max_deg - r.yaw_min_deg) + region.yaw_offset_deg
    return [TablePose(float(a), float(b), float(c)) for a, b, c in zip(x, y, yaw, strict=True)]


def episode_seed(seed: int, mesh: str, episode: int) -> int:
    """The seed of one episode (its simulator reset and its planner's random restarts)."""
    return stable_seed("episode", seed, mesh, episode)


def pose_coverage(region: Region, poses: list[TablePose]) -> dict[str, float]:
    """How much of the region's x, y and yaw ranges the poses span (1.0: end to end)."""
    r = region.pose_range
    xs = np.array([p.x for p in poses])
    ys = np.array([p.y for p in poses])
    yaws = np.array([p.yaw_deg - region.yaw_offset_deg for p in poses])
    span = r.yaw_max_deg - r.yaw_min_deg
    return {
        "x": float(np.ptp(xs) / r.x_extent_m) if r.x_extent_m else 1.0,
        "y": float(np.ptp(ys) / r.y_extent_m) if r.y_extent_m else 1.0,
        "yaw": float(np.ptp(yaws) / span) if span else 1.0,
    }
