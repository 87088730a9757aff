"""A DP3 zarr store read into memory, checked, and cut into training windows as DP3's SequenceSampler does.

The layout (zarr format 2, as DP3 and ``affordgen dataset export`` write it):
``data/point_cloud`` float32 (N, Np, 3), ``data/state`` float32 (N, D), ``data/action`` float32 (N, A),
``meta/episode_ends`` int64 cumulative and exclusive; the store's attributes may name the ``task``.

A window is Tp = horizon consecutive steps of one episode. Windows start from To - 1 steps before the
episode's first step to Ta - 1 steps past its last full window; steps outside the episode repeat its
first or last step (DP3's padding), so the first actions and the last ones are learned too. Only the
first To steps of a window are observed.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from affordgen_ops.policy.errors import DatasetError

ARRAYS = ("data/point_cloud", "data/state", "data/action", "meta/episode_ends")


@dataclass(frozen=True)
class EpisodeStore:
    """Every step of a DP3 store, in memory; ``episode_ends`` as in the store (cumulative, exclusive)."""

    path: Path
    point_cloud: np.ndarray  # (N, Np, 3) float32
    state: np.ndarray  # (N, D) float32
    action: np.ndarray  # (N, A) float32
    episode_ends: np.ndarray  # (E,) int64
    task: str | None = None

    @property
    def n_steps(self) -> int:
        return int(self.action.shape[0])

    @property
    def n_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    @property
    def state_dim(self) -> int:
        return int(self.state.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.action.shape[1])

    @property
    def num_points(self) -> int:
        return int(self.point_cloud.shape[1])

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    def episodes(self, indices: list[int] | np.ndarray) -> EpisodeStore:
        """A store of only these episodes (for a held-out split by episode, never by step)."""
        indices = np.asarray(indices, dtype=np.int64)
        steps = np.concatenate([np.arange(self.episode_starts[i], self.episode_ends[i]) for i in indices])
        lengths = self.episode_ends[indices] - self.episode_starts[indices]
        return EpisodeStore(self.path, self.point_cloud[steps], self.state[steps], self.action[steps],
                            np.cumsum(lengths).astype(np.int64), self.task)

    @cached_property
    def fingerprint(self) -> str:
        """A hash of the whole content: a resumed run must train on exactly the data it started on."""
        digest = hashlib.sha256()
        for array in (self.episode_ends, self.state, self.action, self.point_cloud):
            digest.update(str(array.shape).encode())
            digest.update(np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()[:16]


def load_store(path: Path | str) -> EpisodeStore:
    """Read and check a DP3 store; anything unusable is one ``DatasetError`` naming the store."""
    import zarr

    path = Path(path)
    if not path.exists():
        raise DatasetError(path, "no such DP3 zarr store")
    try:
        root = zarr.open_group(str(path), mode="r")
    except Exception as exc:  # zarr raises several types for "not a group"
        raise DatasetError(path, f"not a zarr store ({type(exc).__name__})") from None
    missing = [key for key in ARRAYS if key not in root]
    if missing:
        raise DatasetError(path, f"not a DP3 store: missing {', '.join(missing)}")
    try:
        cloud, state, action, ends = (root[key][...] for key in ARRAYS)
    except Exception as exc:
        raise DatasetError(path, f"unreadable array ({type(exc).__name__}: {exc})") from None
    task = root.attrs.get("task")
    return _checked(path, cloud, state, action, ends, str(task) if task is not None else None)


def _checked(path: Path, cloud: np.ndarray, state: np.ndarray, action: np.ndarray, ends: np.ndarray,
             task: str | None) -> EpisodeStore:
    if cloud.ndim != 3 or cloud.shape[2] < 3:
        raise DatasetError(path, f"data/point_cloud has shape {cloud.shape}, expected (N, points, 3)")
    if state.ndim != 2 or action.ndim != 2:
        raise DatasetError(path, f"data/state {state.shape} and data/action {action.shape} must be (N, dims)")
    if not len(cloud) == len(state) == len(action):
        raise DatasetError(path, f"mismatched lengths: point_cloud {len(cloud)}, state {len(state)}, "
                                 f"action {len(action)} steps")
    if len(action) == 0:
        raise DatasetError(path, "the store holds no steps")
    ends = np.asarray(ends).reshape(-1)
    if not np.issubdtype(ends.dtype, np.integer):
        raise DatasetError(path, f"meta/episode_ends has dtype {ends.dtype}, expected integers")
    if len(ends) == 0 or ends[0] <= 0 or np.any(np.diff(ends) <= 0) or ends[-1] != len(action):
        raise DatasetError(path, f"meta/episode_ends must rise strictly from >0 to the step count {len(action)} "
                                 f"(got {ends[:3].tolist()}...{ends[-1:].tolist()})")
    cloud = np.asarray(cloud[..., :3], dtype=np.float32)
    for name, array in (("action", action), ("state", state), ("point_cloud", cloud)):
        bad = ~np.isfinite(array)
        if bad.any():
            step = int(np.argwhere(bad)[0][0])
            raise DatasetError(path, f"data/{name} has {int(bad.sum())} NaN/inf values (first at step {step})")
    return EpisodeStore(path, cloud, np.asarray(state, dtype=np.float32), np.asarray(action, dtype=np.float32),
                        ends.astype(np.int64), task)


# --------------------------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------------------------


def window_starts(episode_ends: np.ndarray, horizon: int, n_obs_steps: int, n_action_steps: int) -> np.ndarray:
    """(W, 3) rows of (episode start, episode end, window start) in store steps; a start may lie before
    the episode's first step (padding) and its window may run past its last one.

    DP3's sampler with pad_before = To - 1 and pad_after = Ta - 1: offsets from -(To - 1) to
    length - Tp + Ta - 1 within each episode.
    """
    rows = []
    starts = np.concatenate([[0], episode_ends[:-1]])
    for start, end in zip(starts, episode_ends, strict=True):
        length = int(end - start)
        offsets = np.arange(-(n_obs_steps - 1), length - horizon + n_action_steps)
        if len(offsets) == 0:  # an episode shorter than the windows: one window from its start
            offsets = np.array([-(n_obs_steps - 1)])
        rows.append(np.stack([np.full_like(offsets, start), np.full_like(offsets, end), start + offsets], axis=1))
    return np.concatenate(rows).astype(np.int64)


def window_steps(windows: np.ndarray, horizon: int) -> np.ndarray:
    """(W, Tp) store step of every window position, padded by repeating the episode's first/last step."""
    steps = windows[:, 2:3] + np.arange(horizon)[None, :]
    return np.clip(steps, windows[:, 0:1], windows[:, 1:2] - 1)


@dataclass(frozen=True)
class WindowBatch:
    """Unnormalised arrays of a batch of windows: observations of the first To steps, all Tp actions."""

    point_cloud: np.ndarray  # (B, To, Np, 3)
    state: np.ndarray  # (B, To, D)
    action: np.ndarray  # (B, Tp, A)


class WindowDataset:
    """The training windows of a store, gathered into batches on request."""

    def __init__(self, store: EpisodeStore, horizon: int, n_obs_steps: int, n_action_steps: int) -> None:
        self.store = store
        self.horizon = horizon
        self.n_obs_steps = n_obs_steps
        self.windows = window_starts(store.episode_ends, horizon, n_obs_steps, n_action_steps)

    def __len__(self) -> int:
        return len(self.windows)

    def batch(self, indices: np.ndarray) -> WindowBatch:
        steps = window_steps(self.windows[indices], self.horizon)
        obs = steps[:, : self.n_obs_steps]
        return WindowBatch(self.store.point_cloud[obs], self.store.state[obs], self.store.action[steps])
