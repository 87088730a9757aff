"""A synthetic DP3 store whose right answer is known: reach toward a box seen only in the point cloud.

Each episode puts a box of random size at a random place on the table (z = 0) and the gripper at a
random place above it. Every step the gripper moves a fixed fraction (``GAIN``) of the way toward the
box's centre and closes once it is near. The state is a linearised arm (7 "joints" = a fixed 7x3
matrix times the gripper's position) and 2 finger widths; the action is the next step's 7 joint
targets and a gripper command of +1 (open) or -1 (close), as in the real stores. The box's position
is in no state: a policy must read it from the cloud (box surface plus a small ball of points at the
gripper), so a policy that learns this has learned to use its point encoder.

The store is written with the same layout and compression as ``affordgen dataset export`` (DP3's
zarr format 2, Blosc zstd level 3), so it also serves to test the policy stage without the simulator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from affordgen_ops.storage import atomic_directory

GAIN = 0.2
CLOSE_DISTANCE_M = 0.05
OPEN_FINGER_M = 0.04
#: The share of the cloud's points on the gripper's ball (the rest on the box).
GRIPPER_SHARE = 1 / 16
#: The fixed linear "arm": joints = ARM @ position + ARM_OFFSET (seeded, so every store shares it).
_ARM_RNG = np.random.default_rng(20261217)
ARM = _ARM_RNG.normal(0.0, 1.0, size=(7, 3))
ARM_OFFSET = _ARM_RNG.normal(0.0, 0.3, size=7)


def write_store(path: Path, point_cloud: np.ndarray, state: np.ndarray, action: np.ndarray,
                episode_ends: np.ndarray, attrs: dict | None = None) -> Path:
    """Write arrays in DP3's zarr layout as given (unchecked: tests also write broken stores with it)."""
    import numcodecs
    import zarr

    compressor = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)
    with atomic_directory(Path(path)) as tmp:
        root = zarr.open_group(str(tmp), mode="w", zarr_version=2)
        data, meta = root.create_group("data"), root.create_group("meta")
        n_points = point_cloud.shape[1] if point_cloud.ndim == 3 else 1
        data.create_dataset("point_cloud", data=point_cloud, chunks=(100, n_points, point_cloud.shape[-1]),
                            compressor=compressor)
        data.create_dataset("state", data=state, chunks=(100, state.shape[-1]), compressor=compressor)
        data.create_dataset("action", data=action, chunks=(100, action.shape[-1]), compressor=compressor)
        meta.create_dataset("episode_ends", data=episode_ends, compressor=None)
        root.attrs.update(attrs or {})
    return Path(path)


def _box_surface(rng: np.random.Generator, centre: np.ndarray, half: np.ndarray, count: int) -> np.ndarray:
    """``count`` points uniform over a box's five visible faces (not its bottom), area-weighted."""
    sx, sy, sz = 2 * half
    faces = np.array([sx * sy, sy * sz, sy * sz, sx * sz, sx * sz])  # top, +-x, +-y
    face = rng.choice(5, size=count, p=faces / faces.sum())
    uv = rng.uniform(-1.0, 1.0, size=(count, 3))
    uv[face == 0, 2] = 1.0
    uv[face == 1, 0], uv[face == 2, 0] = 1.0, -1.0
    uv[face == 3, 1], uv[face == 4, 1] = 1.0, -1.0
    return centre + uv * half


def expert_action(position: np.ndarray, box_centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The known answer: (next position, 8-dim action) for a gripper at ``position``."""
    target = position + GAIN * (box_centre - position)
    grip = -1.0 if np.linalg.norm(box_centre - position) < CLOSE_DISTANCE_M else 1.0
    return target, np.concatenate([ARM @ target + ARM_OFFSET, [grip]]).astype(np.float32)


def make_episodes(n_episodes: int, seed: int, steps: int = 24, num_points: int = 1024
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(point_cloud, state, action, episode_ends) of ``n_episodes`` reaching episodes."""
    rng = np.random.default_rng(seed)
    clouds, states, actions = [], [], []
    for _ in range(n_episodes):
        half = rng.uniform(0.02, 0.04, size=3)
        centre = np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), half[2]])
        position = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.25, 0.4)])
        fingers = OPEN_FINGER_M
        gripper_points = max(1, round(num_points * GRIPPER_SHARE))
        box = _box_surface(rng, centre, half, num_points - gripper_points)
        for _ in range(steps):
            ball = rng.normal(0.0, 1.0, size=(gripper_points, 3))
            ball = position + 0.015 * ball / np.linalg.norm(ball, axis=1, keepdims=True)
            clouds.append(np.concatenate([box, ball]))
            states.append(np.concatenate([ARM @ position + ARM_OFFSET, [fingers, fingers]]))
            position, action = expert_action(position, centre)
            actions.append(action)
            fingers = OPEN_FINGER_M if action[-1] > 0 else 0.0
    ends = np.arange(1, n_episodes + 1, dtype=np.int64) * steps
    return (np.asarray(clouds, np.float32), np.asarray(states, np.float32), np.asarray(actions, np.float32), ends)


def write_synthetic_store(path: Path | str, n_episodes: int = 40, seed: int = 0, steps: int = 24,
                          num_points: int = 1024, task: str = "synthetic-reach") -> Path:
    """A synthetic reaching store at ``path`` (replaced atomically); the same seed writes the same store."""
    cloud, state, action, ends = make_episodes(n_episodes, seed, steps, num_points)
    return write_store(Path(path), cloud, state, action, ends, {"task": task, "synthetic": True, "seed": seed})
