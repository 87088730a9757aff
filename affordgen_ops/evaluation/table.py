"""The rollout table of each mesh (a parquet, one row per rollout) and the run's summary with intervals."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from affordgen_ops.evaluation.rollout import RolloutResult
from affordgen_ops.evaluation.stats import wilson_interval
from affordgen_ops.storage import atomic_path

TABLE_NAME = "rollouts.parquet"


def write_mesh_table(path: Path, results: list[RolloutResult]) -> Path:
    """One mesh's rollouts as a parquet (atomically)."""
    rows = {
        "task": [r.task for r in results], "mesh": [r.mesh for r in results],
        "rollout": pa.array([r.index for r in results], pa.int32()),
        "seed": pa.array([r.seed for r in results], pa.int64()),
        "pose_x": [r.poses[0]["x"] if r.poses else None for r in results],
        "pose_y": [r.poses[0]["y"] if r.poses else None for r in results],
        "pose_yaw_deg": [r.poses[0]["yaw_deg"] if r.poses else None for r in results],
        "poses": [json.dumps(r.poses) for r in results],
        "success": [r.success for r in results], "ended_by": [r.ended_by for r in results],
        "reasons": [", ".join(r.reasons) for r in results],
        "steps": pa.array([r.steps for r in results], pa.int32()),
        "keypoint_success": pa.array([r.keypoint_success for r in results], pa.bool_()),
        "metrics": [json.dumps(r.metrics) for r in results],
        "mcap": [r.mcap for r in results], "seconds": [r.seconds for r in results],
    }
    table = pa.table(rows)
    with atomic_path(Path(path)) as tmp:
        pq.write_table(table, tmp)
    return Path(path)


def _rate(successes: int, n: int) -> dict[str, Any]:
    low, high = wilson_interval(successes, n)
    return {"rollouts": n, "successes": successes, "success_rate": round(successes / n, 4) if n else None,
            "interval_95": [round(low, 4), round(high, 4)]}


@dataclass
class EvaluationSummary:
    task: str
    seed: int  #: the user's evaluation seed
    results: list[RolloutResult]
    mesh_errors: dict[str, str] = field(default_factory=dict)  #: meshes that could not be evaluated, and why
    tables: dict[str, str] = field(default_factory=dict)

    def to_json(self, rollouts: bool = False) -> dict[str, Any]:
        ran = [r for r in self.results if r.ended_by != "error"]
        out: dict[str, Any] = {"task": self.task, "seed": self.seed, "verdict": "physical",
                               **_rate(sum(r.success for r in ran), len(ran))}
        per_mesh: dict[str, Any] = {}
        for name in dict.fromkeys([r.mesh for r in self.results] + list(self.mesh_errors)):
            mine = [r for r in self.results if r.mesh == name]
            done = [r for r in mine if r.ended_by != "error"]
            record = _rate(sum(r.success for r in done), len(done))
            record["reasons"] = dict(Counter(x for r in done if not r.success for x in r.reasons))
            record["ended_by"] = dict(Counter(r.ended_by for r in mine))
            errors = [r.reasons[0] for r in mine if r.ended_by == "error" and r.reasons]
            if name in self.mesh_errors or errors:
                record["error"] = self.mesh_errors.get(name) or errors[0]
            truth = [r for r in done if r.keypoint_success is not None]
            if truth:
                agree = sum(r.keypoint_success == r.success for r in truth)
                record["keypoint_agreement"] = round(agree / len(truth), 4)
            if name in self.tables:
                record["table"] = self.tables[name]
            per_mesh[name] = record
        out["meshes"] = per_mesh
        out["reasons"] = dict(Counter(x for r in ran if not r.success for x in r.reasons))
        if rollouts:
            out["rollout_results"] = [r.to_json() for r in self.results]  # "rollouts" is the count
        return out


def summarise(task: str, seed: int, results: list[RolloutResult], out_dir: Path | None = None,
              mesh_errors: dict[str, str] | None = None) -> EvaluationSummary:
    """The run's summary; with ``out_dir``, each mesh's table at ``<out_dir>/<mesh>/rollouts.parquet``."""
    summary = EvaluationSummary(task, seed, sorted(results, key=lambda r: (r.mesh, r.index)), dict(mesh_errors or {}))
    if out_dir is not None:
        for name in dict.fromkeys(r.mesh for r in summary.results):
            path = write_mesh_table(Path(out_dir) / name / TABLE_NAME, [r for r in summary.results if r.mesh == name])
            summary.tables[name] = str(path)
    return summary
