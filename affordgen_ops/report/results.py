"""What the evaluation asset left on disk, read back: one ``GroupResult`` per (task, recipe, mesh group).

``<task>/evaluation`` writes ``<storage>/evaluation/<task>/<recipe>/<group>/summary.json``
(``write_group_summary``: ``EvaluationSummary.to_json()`` plus the run's settings) beside each mesh's
``<mesh>/rollouts.parquet``. The summary is read when it is there: it names the meshes of the latest run
only, so a mesh folder a previous run left behind is not counted. A group evaluated before the summary
existed is rebuilt from its parquets (every row is one rollout) through the evaluation's own ``summarise``.
A recipe or group with no folder is simply absent: the tables show it as "not evaluated", never as 0.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from affordgen_ops.conventions import DATASET_RECIPES, TASKS, stage_dir
from affordgen_ops.errors import AffordGenError
from affordgen_ops.storage import write_json_atomic

if TYPE_CHECKING:
    from affordgen_ops.evaluation.table import EvaluationSummary

EVALUATION_STAGE = "evaluation"
SUMMARY_NAME = "summary.json"
ROLLOUTS_KEY = "rollout_results"
GROUPS = ("source", "seen", "unseen")


@dataclass
class GroupResult:
    """One mesh group's pooled success of one recipe's policy (physical verdict)."""

    task: str
    recipe: str
    group: str
    rollouts: int
    successes: int
    interval_95: tuple[float, float]
    meshes: dict[str, dict[str, Any]] = field(default_factory=dict)  #: per mesh, as ``EvaluationSummary``
    settings: dict[str, Any] = field(default_factory=dict)  #: poses, seed, where the meshes came from
    path: str = ""
    read_from: str = SUMMARY_NAME  #: or "parquet"

    @property
    def success_rate(self) -> float | None:
        return self.successes / self.rollouts if self.rollouts else None

    @property
    def recordings(self) -> list[dict[str, Any]]:
        """Every recorded rollout: ``{"mesh", "mcap", "success"}``, in mesh and rollout order."""
        return [{"mesh": name, **r} for name, mesh in self.meshes.items() for r in mesh.get("recordings", [])]

    def to_json(self) -> dict[str, Any]:
        rate = self.success_rate
        return {"task": self.task, "recipe": self.recipe, "group": self.group, "rollouts": self.rollouts,
                "successes": self.successes, "success_rate": None if rate is None else round(rate, 4),
                "interval_95": [round(x, 4) for x in self.interval_95], "path": self.path,
                "read_from": self.read_from, "settings": self.settings}


def write_group_summary(group_dir: Path, summary: EvaluationSummary, settings: dict[str, Any]) -> Path:
    """``<group_dir>/summary.json``: the evaluation's summary (``EvaluationSummary.to_json()``), every rollout
    under ``rollout_results`` and the run's settings, atomically (what ``read_group`` reads first)."""
    return write_json_atomic(Path(group_dir) / SUMMARY_NAME,
                             {**summary.to_json(rollouts=True), "settings": dict(settings)})


def _recordings_by_mesh(rollouts: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    found: dict[str, list[dict[str, Any]]] = {}
    for r in rollouts:
        if r.get("mcap"):
            found.setdefault(r["mesh"], []).append({"mcap": r["mcap"], "success": bool(r["success"])})
    return found


def _from_summary(path: Path, task: str, recipe: str, group: str) -> GroupResult:
    try:
        data = json.loads(path.read_text())
        meshes = dict(data["meshes"])
        recordings = _recordings_by_mesh(data.get(ROLLOUTS_KEY, []))
        for name, record in meshes.items():
            record["recordings"] = recordings.get(name, [])
        return GroupResult(task, recipe, group, int(data["rollouts"]), int(data["successes"]),
                           tuple(float(x) for x in data["interval_95"]), meshes, dict(data.get("settings", {})),
                           str(path.parent), SUMMARY_NAME)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise AffordGenError(f"{path}: not an evaluation summary ({exc})") from None


def _from_parquets(group_dir: Path, task: str, recipe: str, group: str) -> GroupResult | None:
    import pyarrow.parquet as pq

    from affordgen_ops.evaluation.rollout import RolloutResult
    from affordgen_ops.evaluation.table import TABLE_NAME, summarise

    tables = sorted(group_dir.glob(f"*/{TABLE_NAME}"))
    if not tables:
        return None
    results: list[RolloutResult] = []
    for table in tables:
        try:
            rows = pq.read_table(table).to_pylist()
        except (OSError, ValueError) as exc:
            raise AffordGenError(f"{table}: not a rollout table ({exc})") from None
        for row in rows:
            reasons = [x for x in (row.get("reasons") or "").split(", ") if x]
            results.append(RolloutResult(
                row["task"], row["mesh"], int(row["rollout"]), int(row["seed"]), json.loads(row["poses"] or "[]"),
                bool(row["success"]), row["ended_by"], reasons, int(row["steps"] or 0),
                json.loads(row["metrics"] or "{}"), row["keypoint_success"], row["mcap"], float(row["seconds"] or 0)))
    summary = summarise(task, 0, results)
    data = summary.to_json()
    recordings = _recordings_by_mesh([r.to_json() for r in summary.results])
    meshes = {name: {**record, "recordings": recordings.get(name, [])} for name, record in data["meshes"].items()}
    return GroupResult(task, recipe, group, int(data["rollouts"]), int(data["successes"]),
                       tuple(float(x) for x in data["interval_95"]), meshes, {}, str(group_dir), "parquet")


def read_group(group_dir: Path, task: str, recipe: str, group: str) -> GroupResult | None:
    """The group's result: its ``summary.json``, else its parquets; None when it holds neither."""
    group_dir = Path(group_dir)
    if (group_dir / SUMMARY_NAME).is_file():
        return _from_summary(group_dir / SUMMARY_NAME, task, recipe, group)
    return _from_parquets(group_dir, task, recipe, group) if group_dir.is_dir() else None


def read_task_results(storage_root: Path | None, task: str,
                      evaluation_dirs: Mapping[str, Path] | None = None) -> dict[str, dict[str, GroupResult]]:
    """recipe -> group -> result, for every recipe of ``DATASET_RECIPES`` the task has evaluated.

    The recipes' folders are ``<storage_root>/evaluation/<task>/<recipe>/``, or ``evaluation_dirs`` (recipe ->
    local folder; a recipe absent from it is not evaluated): what a shared storage root's reader fetched.
    """
    if task not in TASKS:
        raise AffordGenError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    if evaluation_dirs is None:
        if storage_root is None:
            raise AffordGenError(f"{task}: no storage root and no evaluation folders to read")
        root = stage_dir(storage_root, EVALUATION_STAGE, TASKS[task].key_prefix)
        evaluation_dirs = {recipe: root / recipe for recipe in DATASET_RECIPES}
    found: dict[str, dict[str, GroupResult]] = {}
    for recipe in DATASET_RECIPES:
        if recipe not in evaluation_dirs:
            continue
        groups = {}
        for group in GROUPS:
            result = read_group(Path(evaluation_dirs[recipe]) / group, task, recipe, group)
            if result is not None:
                groups[group] = result
        if groups:
            found[recipe] = groups
    return found
