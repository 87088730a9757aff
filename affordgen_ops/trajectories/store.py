"""The trajectories file: one parquet per (task, mesh) partition, one row per control step.

Later stages stream it (``pyarrow.parquet.ParquetFile.iter_batches``) and select by column. The schema
(``SCHEMA``, documented in docs/generation.md) repeats the episode's identity on every row -- task,
mesh, episode, seed, pose -- so any slice of rows stands on its own. Vectors are fixed-size lists;
poses are position + (w, x, y, z) quaternion, world frame. When the simulation check was skipped the
observed vectors are NaN and the observed flags null.

Two verdicts per episode: ``success`` is the physical one (``sim.success.physical_*``: contacts, speeds,
poses, the mesh's own geometry -- never the keypoints the trajectory was planned from), and
``keypoint_success`` / ``keypoint_failure_detail`` the keypoint one recorded beside it (null where the run
ended before a verdict, e.g. the object lost from the gripper).

Every attempt, including those that never reached the simulator (IK or planning failures, which have
no rows), is listed in the file's key-value metadata ``affordgen.generation`` with its pose, outcome,
reason and timings; ``read_episodes`` returns that list.

A task with several objects (shoe organizing) keeps every column above, meaning object 0 wherever a
column is about "the object" (``pose_*``, ``object_pose``, ``grasped``, ``contact_*``), and appends
(``schema_for``): ``object_index`` (which object the step's segment handles) and, per further object
``j``, ``object_{j}_pose_x/_y/_yaw_deg`` (its initial pose) and ``object_{j}_pose``, ``object_{j}_grasped``,
``object_{j}_contact_goal``, ``object_{j}_contact_table`` (its observed state). A single-object file has
exactly ``SCHEMA``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from affordgen_ops.errors import AffordGenError
from affordgen_ops.storage import atomic_path

SCHEMA_NAME = "affordgen.trajectories/1"
METADATA_KEY = b"affordgen.generation"


def _vec(width: int) -> pa.DataType:
    return pa.list_(pa.float32(), width)


SCHEMA = pa.schema([
    pa.field("task", pa.dictionary(pa.int8(), pa.string())),
    pa.field("mesh", pa.dictionary(pa.int8(), pa.string())),
    pa.field("episode", pa.int32()),
    pa.field("seed", pa.int64()),  #: the run's seed
    pa.field("episode_seed", pa.int64()),  #: this episode's simulator and planner seed
    pa.field("pose_x", pa.float64()),
    pa.field("pose_y", pa.float64()),
    pa.field("pose_yaw_deg", pa.float64()),
    pa.field("source_demo", pa.dictionary(pa.int8(), pa.string())),
    pa.field("step", pa.int32()),
    pa.field("segment", pa.dictionary(pa.int8(), pa.string())),
    # planned (what was commanded)
    pa.field("planned_qpos", _vec(7)),  #: arm joint targets, rad
    pa.field("planned_gripper", pa.float32()),  #: +1 open, -1 closed
    pa.field("planned_ee_pose", _vec(7)),  #: TCP pose the targets reach (forward kinematics)
    pa.field("action", _vec(8)),  #: what was sent to pd_joint_pos: 7 joint targets (path + lead), gripper
    # observed (what the physics did), the state before this step's action
    pa.field("qpos", _vec(9)),  #: 7 arm joints and 2 fingers
    pa.field("ee_pose", _vec(7)),
    pa.field("gripper_width", pa.float32()),  #: metres between the fingers
    pa.field("object_pose", _vec(7)),
    pa.field("goal_pose", _vec(7)),
    pa.field("grasped", pa.bool_()),
    pa.field("contact_goal", pa.bool_()),  #: object touches the goal object
    pa.field("contact_table", pa.bool_()),  #: object touches the table
    # the episode's outcome, on every row
    pa.field("success", pa.bool_()),
    pa.field("failure_reason", pa.dictionary(pa.int8(), pa.string())),  #: "" | "task" (ik/planning have no rows)
    pa.field("failure_detail", pa.string()),
    # the keypoint verdict, recorded beside the physical one that ``success`` is (null: no verdict reached)
    pa.field("keypoint_success", pa.bool_()),
    pa.field("keypoint_failure_detail", pa.string()),
])


def schema_for(num_objects: int = 1) -> pa.Schema:
    """``SCHEMA`` for one object; for several, ``SCHEMA`` and the per-object columns after it."""
    if num_objects <= 1:
        return SCHEMA
    extra = [pa.field("object_index", pa.int8())]  #: the object the step's segment handles
    for j in range(1, num_objects):
        extra += [pa.field(f"object_{j}_pose_x", pa.float64()), pa.field(f"object_{j}_pose_y", pa.float64()),
                  pa.field(f"object_{j}_pose_yaw_deg", pa.float64()), pa.field(f"object_{j}_pose", _vec(7)),
                  pa.field(f"object_{j}_grasped", pa.bool_()), pa.field(f"object_{j}_contact_goal", pa.bool_()),
                  pa.field(f"object_{j}_contact_table", pa.bool_())]
    return pa.schema(list(SCHEMA) + extra)


@dataclass
class EpisodeRows:
    """One executed (or only planned) episode's per-step arrays."""

    episode: int
    episode_seed: int
    pose: tuple[float, float, float]  #: x, y, yaw_deg
    source_demo: str
    segment: list[str]
    planned_qpos: np.ndarray  #: (N, 7)
    planned_gripper: np.ndarray  #: (N,)
    planned_ee_pose: np.ndarray  #: (N, 7)
    action: np.ndarray  #: (N, 8) what was sent: joint targets (path plus drive-lag lead) and gripper
    observed: dict[str, np.ndarray] | None  #: simcheck.OBSERVED arrays, rows <= N; None without the check
    success: bool | None
    failure_reason: str
    failure_detail: str
    #: several objects only: per step, the object its segment handles (N,), and objects 1..'s initial poses
    object_index: np.ndarray | None = None
    other_poses: list[tuple[float, float, float]] = field(default_factory=list)
    keypoint_success: bool | None = None  #: the keypoint verdict beside ``success`` (the physical one)
    keypoint_failure_detail: str = ""


def _fixed(values: np.ndarray | None, width: int, n: int) -> pa.Array:
    """A fixed-size-list column; NaN-filled when ``values`` is None (pyarrow 25 writes a null fixed-size
    list to parquet as an empty one and then cannot read it back)."""
    if values is None:
        values = np.full((n, width), np.nan, dtype=np.float32)
    flat = pa.array(np.asarray(values, dtype=np.float32).reshape(-1), pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, width)


def _table(task: str, mesh: str, seed: int, rows: EpisodeRows, num_objects: int = 1) -> pa.Table:
    n = len(rows.planned_qpos) if rows.observed is None else len(rows.observed["qpos"])
    obs = rows.observed

    def scalar(name: str, kind):
        if obs is None:
            return pa.nulls(n, kind)
        values = obs[name].reshape(-1)
        return pa.array(values.astype(bool) if kind == pa.bool_() else values.astype(np.float32), kind)

    def rep(value, kind):
        return pa.array([value] * n, kind)

    columns = {
        "task": pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int8)), pa.array([task])),
        "mesh": pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int8)), pa.array([mesh])),
        "episode": rep(rows.episode, pa.int32()),
        "seed": rep(seed, pa.int64()),
        "episode_seed": rep(rows.episode_seed, pa.int64()),
        "pose_x": rep(rows.pose[0], pa.float64()),
        "pose_y": rep(rows.pose[1], pa.float64()),
        "pose_yaw_deg": rep(rows.pose[2], pa.float64()),
        "source_demo": pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int8)), pa.array([rows.source_demo])),
        "step": pa.array(np.arange(n, dtype=np.int32)),
        "segment": pa.array(rows.segment[:n]).dictionary_encode().cast(SCHEMA.field("segment").type),
        "planned_qpos": _fixed(rows.planned_qpos[:n], 7, n),
        "planned_gripper": pa.array(np.asarray(rows.planned_gripper[:n], dtype=np.float32)),
        "planned_ee_pose": _fixed(rows.planned_ee_pose[:n], 7, n),
        "action": _fixed(rows.action[:n], 8, n),
        "qpos": _fixed(None if obs is None else obs["qpos"], 9, n),
        "ee_pose": _fixed(None if obs is None else obs["ee_pose"], 7, n),
        "gripper_width": scalar("gripper_width", pa.float32()),
        "object_pose": _fixed(None if obs is None else obs["object_pose"], 7, n),
        "goal_pose": _fixed(None if obs is None else obs["goal_pose"], 7, n),
        "grasped": scalar("grasped", pa.bool_()),
        "contact_goal": scalar("contact_goal", pa.bool_()),
        "contact_table": scalar("contact_table", pa.bool_()),
        "success": rep(rows.success, pa.bool_()),
        "failure_reason": pa.array([rows.failure_reason] * n).dictionary_encode().cast(
            SCHEMA.field("failure_reason").type),
        "failure_detail": rep(rows.failure_detail, pa.string()),
        "keypoint_success": rep(rows.keypoint_success, pa.bool_()),
        "keypoint_failure_detail": rep(rows.keypoint_failure_detail, pa.string()),
    }
    schema = schema_for(num_objects)
    if num_objects > 1:
        index = np.zeros(n, np.int8) if rows.object_index is None else np.asarray(rows.object_index[:n], np.int8)
        columns["object_index"] = pa.array(index, pa.int8())
        for j in range(1, num_objects):
            x, y, yaw = rows.other_poses[j - 1]
            columns[f"object_{j}_pose_x"] = rep(x, pa.float64())
            columns[f"object_{j}_pose_y"] = rep(y, pa.float64())
            columns[f"object_{j}_pose_yaw_deg"] = rep(yaw, pa.float64())
            columns[f"object_{j}_pose"] = _fixed(None if obs is None else obs[f"object_{j}_pose"], 7, n)
            for key in ("grasped", "contact_goal", "contact_table"):
                columns[f"object_{j}_{key}"] = scalar(f"object_{j}_{key}", pa.bool_())
    return pa.Table.from_arrays([columns[f.name] for f in schema], schema=schema)


def write_trajectories(path: Path, task: str, mesh: str, seed: int, episodes: list[EpisodeRows],
                       metadata: dict[str, Any], num_objects: int = 1) -> Path:
    """Write the partition's parquet atomically (the whole file or nothing); ``num_objects`` > 1 adds the
    per-object columns (``schema_for``)."""
    tables = [_table(task, mesh, seed, e, num_objects) for e in episodes]
    table = pa.concat_tables(tables).unify_dictionaries() if tables else schema_for(num_objects).empty_table()
    if tables:
        table = table.combine_chunks()
    record = {"schema": SCHEMA_NAME, **metadata}
    table = table.replace_schema_metadata({METADATA_KEY: json.dumps(record).encode()})
    with atomic_path(Path(path)) as tmp:
        pq.write_table(table, tmp, compression="zstd", row_group_size=64 * 1024)
    return Path(path)


def read_metadata(path: Path) -> dict[str, Any]:
    """The file's ``affordgen.generation`` record: run parameters, summary and every attempt."""
    path = Path(path)
    if not path.is_file():
        raise AffordGenError(f"{path.name}: no trajectories file here")
    try:
        meta = pq.read_schema(path).metadata or {}
    except (pa.ArrowInvalid, OSError) as exc:
        raise AffordGenError(f"{path.name}: not a readable parquet file ({exc})") from None
    if METADATA_KEY not in meta:
        raise AffordGenError(f"{path.name}: not an AffordGen trajectories file (no {METADATA_KEY.decode()} metadata)")
    record = json.loads(meta[METADATA_KEY])
    if record.get("schema") != SCHEMA_NAME:
        raise AffordGenError(f"{path.name}: schema {record.get('schema')!r}, this reader knows {SCHEMA_NAME!r}")
    return record


def read_episodes(path: Path) -> list[dict[str, Any]]:
    """Every attempt of the partition: episode, pose, success, failure reason and detail, timings."""
    return list(read_metadata(path)["episodes"])


def read_trajectories(path: Path, columns: list[str] | None = None, successes_only: bool = False) -> pa.Table:
    """The per-step table (optionally only some columns, only successful episodes)."""
    read_metadata(path)
    filters = [("success", "==", True)] if successes_only else None
    return pq.read_table(path, columns=columns, filters=filters)
