"""Random initial poses ``T'`` of the manipulated object: the task's whole range of position and yaw.

The paper's point over DemoGen is that generated demonstrations vary the object's orientation, not only
its position, so the poses span the task's full start region (``sim.scene.Region``: the position box and
the yaw interval of ``conventions.TASKS[task].pose_range``). A Latin hypercube over (x, y, yaw) spreads
even a handful of poses across the whole range, where independent draws would often bunch up; it is
seeded by the run's seed and the mesh's name, so one mesh's poses never depend on which other meshes
are generated, and the same seed gives the same poses.

A task with several objects (shoe organizing: the nearer and the farther shoe) draws each object's poses
over its own start region (``sample_object_poses``): object 0 exactly as a single object would be drawn,
each further object by its own Latin hypercube, and where two objects would overlap at the start
(``AffordGenEnv.poses_apart``) the later one is redrawn uniformly in its region, by a seed of the run, the
mesh, the episode and the try -- deterministic, and never a start the task's own sampler would refuse.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence

import numpy as np

from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.scene import Region, TablePose


def stable_seed(*parts: object) -> int:
    """A 32-bit seed from any values, the same in every process (Python's ``hash`` of a str is not)."""
    text = "\x1f".join(str(p) for p in parts)
    return int(hashlib.sha256(text.encode("utf-8")).hexdigest()[:8], 16)


def sample_poses(region: Region, count: int, seed: int, mesh: str = "", object_index: int = 0) -> list[TablePose]:
    """``count`` table poses covering ``region`` (Latin hypercube in x, y and yaw); ``object_index`` > 0 draws
    another object's, independently of object 0's."""
    from scipy.stats import qmc

    if count < 1:
        raise AffordGenError(f"the number of poses must be at least 1, not {count}")
    parts = ("poses", seed, mesh) if object_index == 0 else ("poses", seed, mesh, "object", object_index)
    unit = qmc.LatinHypercube(d=3, seed=stable_seed(*parts)).random(count)
    r = region.pose_range
    x = region.center[0] + (unit[:, 0] - 0.5) * r.x_extent_m
    y = region.center[1] + (unit[:, 1] - 0.5) * r.y_extent_m
    yaw = r.yaw_min_deg + unit[:, 2] * (r.yaw_max_deg - r.yaw_min_deg) + region.yaw_offset_deg
    return [TablePose(float(a), float(b), float(c)) for a, b, c in zip(x, y, yaw, strict=True)]


def sample_object_poses(regions: Sequence[Region], count: int, seed: int, mesh: str = "",
                        apart: Callable[[list[TablePose]], bool] | None = None,
                        max_tries: int = 200) -> list[list[TablePose]]:
    """``count`` episodes' poses of every object (``[episode][object]``), each object over its own region.

    Object 0's poses are ``sample_poses(regions[0], ...)``; where ``apart`` says an episode's objects
    overlap, the later objects are redrawn uniformly in their regions (seeded by the episode and the try)
    until they are apart, at most ``max_tries`` times (then the episode is an error: the regions cannot hold
    the objects apart).
    """
    columns = [sample_poses(r, count, seed, mesh, i) for i, r in enumerate(regions)]
    episodes = [list(poses) for poses in zip(*columns, strict=True)]
    if apart is None:
        return episodes
    for e, poses in enumerate(episodes):
        tries = 0
        while not apart(poses):
            if tries == max_tries:
                raise AffordGenError(f"{mesh}: no start poses of its {len(regions)} objects apart in {max_tries} "
                                     f"draws (episode {e})")
            rng = np.random.RandomState(stable_seed("apart", seed, mesh, e, tries))
            poses[1:] = [r.sample(rng) for r in regions[1:]]
            tries += 1
    return episodes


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
