"""``affordgen protocol``: a preset's whole chain, for every method, through the assets, as ordinary runs.

For each task of the preset (``affordgen_ops.report.protocol.PRESETS``), in order:

1. ``source_demos[<task>]`` with expert demonstrations that carry camera clouds (the episodes need them);
2. the canonical meshes of every library mesh of the category (CPGen-style's stretch spans their boxes)
   and the keypoint correspondences of the meshes AffordGen generates on (the seen ones);
3. ``<task>/trajectories`` on those meshes (poses per mesh: ``ProtocolPreset.trajectory_poses``), then
   ``<task>/episodes``;
4. ``<task>/baseline_trajectories`` and ``<task>/baseline_episodes`` for the baselines the preset has;
5. per recipe: ``<task>/dataset``, ``<task>/policy`` (the preset's policy and steps), ``<task>/evaluation``
   (the preset's poses and unseen meshes, the user's evaluation seed; ``unseen_dir`` when the user gives
   ``--eval-meshes`` or the library has too few unseen meshes, ``prepare_eval_meshes``);
6. ``<task>/report``, and at the end ``report`` over every task.

Every run is an ordinary run of the code location's jobs on the instance under ``DAGSTER_HOME``
(``commands.launch_job_run``, as ``pipelines.demo`` does), so it shows in ``make dev``; a partition up to date
(``commands.Freshness``) with the same settings is not run again, so a second call takes minutes, not hours.
A failed run is one line; what depends on it is skipped, the rest goes on.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from affordgen_ops.conventions import DATASET_RECIPES, TASKS, mesh_split
from affordgen_ops.errors import AffordGenError
from affordgen_ops.report.protocol import ProtocolPreset, estimate, library_unseen, prepare_eval_meshes

if TYPE_CHECKING:
    import dagster as dg

ASSET_JOB = "__ASSET_JOB"
PROTOCOL_STAGE = "protocol"


@dataclass
class PlannedRun:
    """One run of the plan: a job's partition, its assets, their config, what makes it up to date."""

    label: str
    job: str
    partition: str | None
    keys: list[tuple[str, ...]]
    ops: dict[str, Any] | None = None
    settings: Mapping[str, object] = field(default_factory=dict)  #: metadata that must match to skip
    at_least: Mapping[str, int] = field(default_factory=dict)  #: metadata that must reach a value to skip
    digest: str | None = None
    force: bool = False
    needs: tuple[str, ...] = ()  #: labels that must not have failed
    recipe: str | None = None
    status: str = "planned"
    seconds: float = 0.0
    detail: str = ""


@dataclass
class ProtocolRun:
    preset: ProtocolPreset
    eval_seed: int
    eval_meshes: dict[str, str] = field(default_factory=dict)  #: task -> folder used as the unseen group
    problems: list[str] = field(default_factory=list)  #: what stops it from running (a dry run lists them)
    runs: list[PlannedRun] = field(default_factory=list)
    results: dict[str, dict] = field(default_factory=dict)  #: task -> recipe -> group -> GroupResult
    reports: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def failed(self) -> list[PlannedRun]:
        return [r for r in self.runs if r.status == "failed"]

    def rows(self) -> list[dict[str, Any]]:
        """Per task and recipe: method, ``source`` and ``unseen`` cells (rate, 95 % interval, counts)."""
        from affordgen_ops.report.tables import METHOD_LABELS, cell

        rows = []
        for task in self.preset.tasks:
            for recipe in self.preset.recipes:
                groups = self.results.get(task, {}).get(recipe, {})
                rows.append({"task": task, "method": DATASET_RECIPES[recipe].method,
                             "label": METHOD_LABELS[DATASET_RECIPES[recipe].method], "recipe": recipe,
                             **{g: cell(groups.get(g)).to_json() for g in ("source", "unseen")}})
        return rows

    def to_json(self) -> dict[str, Any]:
        return {"preset": self.preset.name, "tasks": list(self.preset.tasks), "eval_seed": self.eval_seed,
                "eval_meshes": self.eval_meshes, "methods": self.rows(), "reports": self.reports,
                "runs": [{"label": r.label, "status": r.status, "seconds": round(r.seconds, 1), "detail": r.detail}
                         for r in self.runs],
                "failed": [{"label": r.label, "error": r.detail} for r in self.failed],
                "seconds": round(self.seconds, 1), "estimate": estimate(self.preset).to_json()}


def _digest(library: Path, category: str, key: str) -> str | None:
    from affordgen_ops.meshes.catalog import entry_hash, resolve_key

    try:
        return entry_hash(resolve_key(library, category, key))
    except Exception:  # the run itself reports a missing mesh in one line
        return None


def eval_meshes_dir(storage: Path, preset: ProtocolPreset, task: str) -> Path:
    return Path(storage) / PROTOCOL_STAGE / TASKS[task].key_prefix / f"eval_meshes_seed_{preset.eval_mesh_seed}"


def plan_protocol(preset: ProtocolPreset, library: Path, storage: Path, eval_seed: int = 0,
                  eval_meshes: Path | None = None, source_force: Callable[[str], bool] | None = None,
                  write: bool = False, strict: bool = True) -> ProtocolRun:
    """The runs of ``preset`` on this library, in order; ``write`` prepares the evaluation meshes folder.
    A library too small for the recipes raises (``strict``) or is listed in ``problems``."""
    from affordgen_ops.meshes.catalog import list_meshes
    from affordgen_ops.policy.config import PRESETS as POLICY_PRESETS

    protocol = ProtocolRun(preset, eval_seed)
    steps = preset.policy_steps or int(POLICY_PRESETS[preset.policy_preset]["steps"])
    for task_name in preset.tasks:
        task = TASKS[task_name]
        p, category = task.key_prefix, task.category
        keys = sorted(e.key for e in list_meshes(library, category)) if (Path(library) / category).is_dir() else []
        seen = [k for k in keys if mesh_split(k) == "seen"]
        poses = preset.trajectory_poses()
        if len(seen) < len(poses):
            count = int(len(poses) / 0.7) + 10  # conventions.mesh_split keeps about 70 % seen
            problem = (f"{Path(library) / category}: {len(seen)} seen {category} meshes, the {preset.name} preset's "
                       f"AffordGen recipes need {len(poses)} (generate a library: affordgen meshes generate --category "
                       f"{category} --count {count} --seed 0 --out LIBRARY/{category}, then AFFORDGEN_MESH_LIBRARY="
                       f"LIBRARY)")
            if strict:
                raise AffordGenError(problem)
            protocol.problems.append(problem)
            poses = poses[: len(seen)]
        chosen = seen[: len(poses)]
        if eval_meshes is not None:
            unseen_dir: Path | None = Path(eval_meshes)
            if not unseen_dir.is_dir():
                raise AffordGenError(f"{unseen_dir}: not a folder of meshes")
        else:
            target = eval_meshes_dir(storage, preset, task_name)
            short = len(library_unseen(library, category)) < preset.unseen_meshes
            unseen_dir = (prepare_eval_meshes(library, task_name, preset.unseen_meshes, target, preset.eval_mesh_seed)
                          if write else (target if short else None))
        protocol.eval_meshes[task_name] = str(unseen_dir) if unseen_dir else f"library ({category}, unseen split)"
        source_label = f"source_demos/{task_name}"
        force = source_force(task_name) if source_force else False
        runs = [PlannedRun(source_label, "source_demos_job", task_name, [("source_demos",)], force=force, ops={
            "source_demos": {"config": {"episodes": preset.source_episodes if force else 0, "seed": 0,
                                        "point_clouds": True}}})]
        for key in keys:
            selection = [(category, "canonical_meshes")] + ([(p, "keypoint_correspondences")] if key in chosen else [])
            runs.append(PlannedRun(f"{category}/{key}", f"{category}_meshes_job", key, selection,
                                   digest=_digest(library, category, key), needs=(source_label,)))
        for key, n in zip(chosen, poses, strict=True):
            settings = {"poses": n, "seed": 0}
            runs.append(PlannedRun(f"{p}/trajectories/{key}", f"{category}_trajectories_job", key,
                                   [(p, "trajectories")], {f"{p}__trajectories": {"config": settings}}, settings,
                                   digest=_digest(library, category, key), needs=(f"{category}/{key}",)))
            runs.append(PlannedRun(f"{p}/episodes/{key}", ASSET_JOB, key, [(p, "episodes")],
                                   needs=(f"{p}/trajectories/{key}",)))
        methods = [m for m in ("demogen", "cpgen") if preset.baseline_demos(m)]
        for method in methods:
            demos = preset.baseline_demos(method)
            runs.append(PlannedRun(f"{p}/baseline_trajectories/{method}", ASSET_JOB, method,
                                   [(p, "baseline_trajectories")],
                                   {f"{p}__baseline_trajectories": {"config": {"demos": demos, "seed": 0}}},
                                   {"seed": 0}, {"attempts": demos}, needs=(source_label,)))
            runs.append(PlannedRun(f"{p}/baseline_episodes/{method}", ASSET_JOB, method, [(p, "baseline_episodes")],
                                   needs=(f"{p}/baseline_trajectories/{method}",)))
        for recipe in preset.recipes:
            method = DATASET_RECIPES[recipe].method
            data_needs = (tuple(f"{p}/episodes/{k}" for k in chosen) if method == "affordgen"
                          else (f"{p}/baseline_episodes/{method}",))
            evaluation = {"poses": preset.poses, "seed": eval_seed, "unseen_meshes": preset.unseen_meshes,
                          "seen_meshes": preset.seen_meshes, "workers": preset.eval_workers,
                          "unseen_dir": str(unseen_dir) if unseen_dir else ""}
            runs += [
                PlannedRun(f"{p}/dataset/{recipe}", ASSET_JOB, recipe, [(p, "dataset")], needs=data_needs,
                           recipe=recipe),
                PlannedRun(f"{p}/policy/{recipe}", ASSET_JOB, recipe, [(p, "policy")],
                           {f"{p}__policy": {"config": {"preset": preset.policy_preset, "steps": steps}}},
                           {"preset": preset.policy_preset, "steps": steps}, needs=(f"{p}/dataset/{recipe}",),
                           recipe=recipe),
                PlannedRun(f"{p}/evaluation/{recipe}", ASSET_JOB, recipe, [(p, "evaluation")],
                           {f"{p}__evaluation": {"config": evaluation}},
                           {"seed": eval_seed, "poses": preset.poses, "unseen_dir": evaluation["unseen_dir"]},
                           needs=(f"{p}/policy/{recipe}",), recipe=recipe),
            ]
        runs.append(PlannedRun(f"{p}/report", ASSET_JOB, None, [(p, "report")], force=True))
        protocol.runs += runs
    protocol.runs.append(PlannedRun("report", ASSET_JOB, None, [("report",)], force=True))
    return protocol


def _latest_metadata(instance: dg.DagsterInstance, key: dg.AssetKey, partition: str | None) -> dict:
    import dagster as dg

    records = instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=key, asset_partitions=[partition] if partition else None), limit=1).records
    return {k: v.value for k, v in records[0].asset_materialization.metadata.items()} if records else {}


def _source_needs_recording(storage: Path, task: str, episodes: int) -> bool:
    """Record anew unless ``episodes`` source demonstrations with camera clouds are there."""
    from affordgen_ops.demos import read_demo
    from affordgen_ops.task_source import source_demo_paths

    paths = source_demo_paths(Path(storage) / "source_demos" / task)
    with_clouds = 0
    for path in paths:
        try:
            demo = read_demo(path)
        except Exception:  # an unreadable demonstration is recorded again
            continue
        with_clouds += int(demo.points.ndim == 3 and demo.points.shape[1] > 0)
    return with_clouds < episodes


def run_protocol(preset: ProtocolPreset, eval_seed: int = 0, eval_meshes: Path | None = None,
                 progress: bool = True, log_level: str = "CRITICAL",
                 on_run: Callable[[PlannedRun], None] | None = None) -> ProtocolRun:
    """Run the plan on the instance under ``DAGSTER_HOME`` and read the results back."""
    from pipelines.commands import ensure_dagster_home

    ensure_dagster_home()
    import dagster as dg
    from tqdm import tqdm

    from affordgen_ops.report import read_task_results
    from pipelines.commands import Freshness, failure_line, launch_job_run, sync_partitions
    from pipelines.definitions import defs

    start = time.monotonic()
    instance = dg.DagsterInstance.get()
    library = Path(defs.resources["mesh_library"].root)
    storage = Path(defs.resources["storage"].root)
    sync_partitions(instance, library, sorted({TASKS[t].category for t in preset.tasks}))
    protocol = plan_protocol(preset, library, storage, eval_seed, eval_meshes,
                             lambda t: _source_needs_recording(storage, t, preset.source_episodes), write=True)
    freshness = Freshness(instance, defs)
    failed: set[str] = set()
    bar = tqdm(protocol.runs, desc=f"protocol {preset.name}", unit="run", disable=not progress, file=sys.stderr)
    for run in bar:
        bar.set_postfix_str(run.label)
        keys = [dg.AssetKey(list(k)) for k in run.keys]
        blocked = [n for n in run.needs if n in failed]
        if blocked:
            run.status, run.detail = "skipped", f"{blocked[0]} failed"
            failed.add(run.label)
        else:
            meta = [_latest_metadata(instance, k, run.partition) for k in keys]
            fresh = not run.force and all(freshness.is_up_to_date(k, run.partition, run.digest) for k in keys) and all(
                m.get(n) == v for m in meta for n, v in run.settings.items()) and all(
                int(m.get(n) or 0) >= v for m in meta for n, v in run.at_least.items())
            if fresh:
                run.status = "up to date"
            else:
                config: dict = {"loggers": {"console": {"config": {"log_level": log_level}}}}
                if run.ops:
                    config["ops"] = run.ops
                began = time.monotonic()
                result = launch_job_run(run.job, run.partition, instance, keys, config,
                                 {"affordgen/launched_by": f"affordgen protocol --preset {preset.name}"})
                run.seconds = time.monotonic() - began
                run.status = "ran" if result.success else "failed"
                if not result.success:
                    run.detail = failure_line(result)
                    failed.add(run.label)
        if on_run is not None:
            on_run(run)
    bar.close()
    protocol.results = {t: read_task_results(storage, t) for t in preset.tasks}
    protocol.reports = {t: str(storage / "report" / TASKS[t].key_prefix) for t in preset.tasks}
    protocol.reports["all"] = str(storage / "report" / "all")
    protocol.seconds = time.monotonic() - start
    return protocol
