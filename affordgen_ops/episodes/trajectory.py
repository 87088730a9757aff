"""Reading the trajectories parquet episode by episode (streamed: memory does not grow with the file).

Only the columns the renderer needs are read (``trajectories.store``'s schema, docs/generation.md). A
file that is not a trajectories parquet, is truncated, lacks a column, or holds NaN in a state the
renderer poses the scene by (a planned-only run) fails with one line naming the file and the problem.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from affordgen_ops.errors import AffordGenError
from affordgen_ops.trajectories.store import read_metadata

BASE_COLUMNS = ("task", "mesh", "episode", "seed", "episode_seed", "pose_x", "pose_y", "pose_yaw_deg",
                "source_demo", "step", "segment", "action", "qpos", "ee_pose", "gripper_width", "object_pose",
                "goal_pose", "success")
#: States the scene is posed by: NaN in any of them makes the episode unrenderable.
STATE_COLUMNS = ("qpos", "object_pose", "goal_pose")
_SKILL = re.compile(r"^skill(?:_(\d+))?$")


@dataclass
class TrajectoryEpisode:
    """One episode's rows: per-step arrays (T steps) and the episode's identity."""

    task: str
    mesh: str
    episode: int
    seed: int
    episode_seed: int
    pose: tuple[float, float, float]  #: x, y, yaw_deg of object 0
    source_demo: str
    success: bool
    segment: list[str]
    qpos: np.ndarray  #: (T, 9)
    action: np.ndarray  #: (T, 8)
    ee_pose: np.ndarray  #: (T, 7)
    gripper_width: np.ndarray  #: (T,)
    object_pose: np.ndarray  #: (T, K, 7)
    goal_pose: np.ndarray  #: (T, 7)

    @property
    def num_steps(self) -> int:
        return len(self.qpos)

    def skill_spans(self) -> list[tuple[int, int]]:
        """[start, end) of each skill segment, in object order (``skill`` or ``skill_<i>``)."""
        spans: dict[int, list[int]] = {}
        for t, name in enumerate(self.segment):
            match = _SKILL.match(name)
            if match:
                k = int(match.group(1) or 0)
                span = spans.setdefault(k, [t, t + 1])
                span[1] = t + 1
        return [tuple(spans[k]) for k in sorted(spans)]


def _fixed(column: pa.ChunkedArray | pa.Array, width: int) -> np.ndarray:
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    return np.asarray(arr.flatten().to_numpy(zero_copy_only=False), dtype=np.float64).reshape(-1, width)


def _episode(path: Path, table: pa.Table, num_objects: int) -> TrajectoryEpisode:
    d = {name: table.column(name) for name in table.column_names}

    def first(name: str):
        return d[name][0].as_py()

    poses = [_fixed(d["object_pose"], 7)] + [_fixed(d[f"object_{j}_pose"], 7) for j in range(1, num_objects)]
    episode = TrajectoryEpisode(
        task=str(first("task")), mesh=str(first("mesh")), episode=int(first("episode")), seed=int(first("seed")),
        episode_seed=int(first("episode_seed")),
        pose=(float(first("pose_x")), float(first("pose_y")), float(first("pose_yaw_deg"))),
        source_demo=str(first("source_demo")), success=bool(first("success")),
        segment=[str(s) for s in d["segment"].to_pylist()],
        qpos=_fixed(d["qpos"], 9), action=_fixed(d["action"], 8), ee_pose=_fixed(d["ee_pose"], 7),
        gripper_width=np.asarray(d["gripper_width"].to_numpy(zero_copy_only=False), dtype=np.float64),
        object_pose=np.stack(poses, axis=1), goal_pose=_fixed(d["goal_pose"], 7),
    )
    for name, values in (("qpos", episode.qpos), ("object_pose", episode.object_pose),
                         ("goal_pose", episode.goal_pose), ("action", episode.action)):
        bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            step = int(np.flatnonzero(bad)[0])
            raise AffordGenError(f"{path.name}: episode {episode.episode} has NaN {name} at step {step} "
                                 "(a planned-only file? render needs the simulation check's observed states)")
    return episode


def num_objects_of(path: Path) -> int:
    """How many objects the file's episodes have (``object_<j>_pose`` columns)."""
    names = pq.read_schema(path).names
    return 1 + sum(1 for n in names if re.fullmatch(r"object_\d+_pose", n))


def iter_episodes(path: Path | str, successes_only: bool = True, batch_rows: int = 2048) -> Iterator[TrajectoryEpisode]:
    """Yield the file's episodes in file order (successful ones only unless ``successes_only`` is False)."""
    path = Path(path)
    read_metadata(path)  # a foreign or unreadable file fails here, in one line
    try:
        k = num_objects_of(path)
        columns = list(BASE_COLUMNS) + [f"object_{j}_pose" for j in range(1, k)]
        missing = [c for c in columns if c not in pq.read_schema(path).names]
        if missing:
            raise AffordGenError(f"{path.name}: not a trajectories file this renderer reads (no {', '.join(missing)})")
        reader = pq.ParquetFile(path)
        pending: list[pa.RecordBatch] = []
        pending_episode = None
        for batch in reader.iter_batches(batch_size=batch_rows, columns=columns):
            episodes = batch.column("episode").to_numpy(zero_copy_only=False)
            bounds = [0, *(np.flatnonzero(np.diff(episodes)) + 1).tolist(), len(episodes)]
            for start, end in itertools.pairwise(bounds):
                if pending and episodes[start] != pending_episode:
                    yield from _flush(path, pending, k, successes_only)
                    pending = []
                pending.append(batch.slice(start, end - start))
                pending_episode = episodes[start]
        yield from _flush(path, pending, k, successes_only)
    except (pa.ArrowInvalid, OSError) as exc:
        raise AffordGenError(f"{path.name}: not a readable trajectories parquet ({str(exc).splitlines()[0][:100]})") \
            from None


def _flush(path: Path, batches: list[pa.RecordBatch], k: int, successes_only: bool) -> Iterator[TrajectoryEpisode]:
    if not batches:
        return
    table = pa.Table.from_batches(batches)
    if len(table) == 0:
        return
    if successes_only and not table.column("success")[0].as_py():
        return
    yield _episode(path, table, k)
