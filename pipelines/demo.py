"""The main job, ``make demo`` (= ``affordgen pipeline demo``): the whole chain on the bundled library.

1. every task's source, with its expert demonstrations recorded (``source_demos``, ``episodes >= 1``);
2. the canonical meshes and keypoint correspondences of a few meshes per task;
3. simulation-checked demonstrations on those meshes (``<task>/trajectories``);
4. every later stage the code location has (``DOWNSTREAM_STAGES``: episodes, dataset, policy,
   evaluation), for the plan's ``downstream_tasks`` (the small plan: knife-cut, a short ``cpu`` policy,
   rollouts on an unseen knife): a stage that is not in the Definitions is listed as such in the
   summary, and runs as soon as its asset exists, with no change here (``DOWNSTREAM_STAGES``, and its
   run config in ``DemoPlan.stage_config``);
5. a summary table: per task, demonstrations made, yield, time and where the files are.

Every run is an ordinary run of the code location's jobs (``commands.launch_job_run``), so it shows in
``make dev``; a partition already up to date (same input hash, same code version, newer than its
parents, same settings) is not run again, so a second ``make demo`` takes seconds. ``DEMO_PLANS``
holds the small plan (the default, about 15 minutes on 2 cores) and the full one (``--full``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from affordgen_ops.conventions import TASKS, mesh_split, source_keys

if TYPE_CHECKING:
    import dagster as dg

#: Stages after generation, in order; each is an asset ``<task>/<stage>`` once its engineer adds it.
DOWNSTREAM_STAGES = ("episodes", "dataset", "policy", "evaluation")
#: The implicit job of every asset (what the UI's "Materialize" button runs).
ASSET_JOB = "__ASSET_JOB"


@dataclass(frozen=True)
class DemoPlan:
    """How much of the library the demo runs through each stage."""

    name: str
    tasks: tuple[str, ...] = tuple(TASKS)
    #: non-source meshes of each task's category that get trajectories (None: every mesh of the library)
    meshes_per_task: int | None = 2
    poses: int = 2
    seed: int = 0
    source_episodes: int = 1
    #: point clouds in every source demonstration (generation does not read them; a minute each on software
    #: Vulkan); the ``downstream_tasks`` get them anyway, since their episodes take the goal's points from them
    source_point_clouds: bool = False
    #: tasks whose later stages (episodes ... evaluation) run; the policy is trained for these only. Knife
    #: cutting: four of the bundled knives are on the seen side of ``conventions.mesh_split`` (the 4x5
    #: recipe needs four seen meshes; the bundled mugs have three), its yield is high and its hulls are cheap.
    downstream_tasks: tuple[str, ...] = ("knife-cut",)
    #: seen meshes (sources included) and poses per mesh of a downstream task's trajectories: the recipe's
    #: meshes x demonstrations per mesh, with room for failures
    downstream_meshes: int | None = 4
    downstream_poses: int = 6
    #: partition of the stages partitioned by training-set recipe (``conventions.DATASET_RECIPES``)
    dataset_recipe: str = "affordgen_4x5"
    #: run config per downstream stage: the op's ``config`` block (the small plan: a short ``cpu`` training
    #: run, and two rollouts on an unseen mesh)
    stage_config: Mapping[str, Mapping[str, object]] = field(default_factory=lambda: {
        "policy": {"preset": "cpu", "steps": 300, "batch_size": 16},
        "evaluation": {"poses": 2, "unseen_meshes": 1, "seen_meshes": 0},
    })

    def only(self, tasks: Iterable[str]) -> DemoPlan:
        tasks = tuple(tasks)
        return replace(self, tasks=tasks, downstream_tasks=tuple(t for t in self.downstream_tasks if t in tasks))

    def meshes(self, task: str) -> int | None:
        if task in self.downstream_tasks:
            return None if self.meshes_per_task is None or self.downstream_meshes is None else max(
                self.meshes_per_task, self.downstream_meshes)
        return self.meshes_per_task

    def clouds_for(self, task: str) -> bool:
        """Whether the task's source is recorded with camera clouds: episodes take the goal's points from them."""
        return self.source_point_clouds or task in self.downstream_tasks

    def poses_for(self, task: str) -> int:
        return max(self.poses, self.downstream_poses) if task in self.downstream_tasks else self.poses


DEMO_PLANS: dict[str, DemoPlan] = {
    "small": DemoPlan("small"),
    "full": DemoPlan("full", meshes_per_task=None, poses=10, source_episodes=3, source_point_clouds=True,
                     downstream_meshes=None, downstream_poses=10, stage_config={}),
}


@dataclass
class TaskRow:
    task: str
    source_demos: int = 0
    meshes: list[str] = field(default_factory=list)
    attempts: int = 0
    successes: int = 0
    seconds: float = 0.0
    files: list[str] = field(default_factory=list)


@dataclass
class DemoReport:
    plan: DemoPlan
    rows: dict[str, TaskRow] = field(default_factory=dict)
    stages: list[tuple[str, str, str, str]] = field(default_factory=list)  #: (asset, partition, status, detail)
    failed: list[tuple[str, str]] = field(default_factory=list)
    ran: int = 0
    skipped: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed and any(r.successes for r in self.rows.values())


def _latest_metadata(instance: dg.DagsterInstance, key: dg.AssetKey, partition: str | None) -> dict:
    import dagster as dg

    records = instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=key, asset_partitions=[partition] if partition else None), limit=1).records
    if not records:
        return {}
    return {k: v.value for k, v in records[0].asset_materialization.metadata.items()}


def choose_meshes(keys: list[str], category: str, count: int | None, training: bool = False) -> list[str]:
    """The first ``count`` meshes of the category that are no task's source (sorted keys: deterministic);
    for a task whose policy is trained (``training``), its seen meshes, sources included: the dataset takes
    seen meshes only, and evaluation the unseen ones, which generation never touches."""
    if training:
        candidates = [k for k in sorted(keys) if mesh_split(k) == "seen"]
    else:
        candidates = [k for k in sorted(keys) if k not in source_keys(category)]
    return candidates if count is None else candidates[:count]


class _Runner:
    """Launches one partition at a time, skipping fresh ones, and keeps the report's counts and times."""

    def __init__(self, instance, defs, report: DemoReport, log_level: str, bar) -> None:
        from pipelines.commands import Freshness

        self.instance, self.defs, self.report, self.bar = instance, defs, report, bar
        self.freshness = Freshness(instance, defs)
        self.log_level = log_level

    def run(self, label: str, job_name: str, partition: str | None, keys: list[dg.AssetKey],
            digest: str | None, ops: dict | None = None, settings: Mapping[str, object] | None = None,
            force: bool = False) -> float:
        """Run unless every key is up to date with these settings; return the seconds spent (0 when skipped)."""
        from pipelines.commands import failure_line, launch_job_run

        self.bar.set_postfix_str(label)
        fresh = not force and all(self.freshness.is_up_to_date(k, partition, digest) for k in keys) and all(
            _latest_metadata(self.instance, k, partition).get(name) == value
            for k in keys for name, value in (settings or {}).items())
        if fresh:
            self.report.skipped += 1
            return 0.0
        run_config: dict = {"loggers": {"console": {"config": {"log_level": self.log_level}}}}
        if ops:
            run_config["ops"] = ops
        start = time.monotonic()
        result = launch_job_run(job_name, partition, self.instance, keys, run_config,
                                tags={"affordgen/launched_by": "affordgen pipeline demo"})
        self.report.ran += 1
        if not result.success:
            self.report.failed.append((label, failure_line(result)))
        return time.monotonic() - start


def _downstream_partitions(graph, key, plan: DemoPlan, meshes: list[str]) -> list[str | None]:
    import dagster as dg

    partitions_def = graph.get(key).partitions_def
    if partitions_def is None:
        return [None]
    if isinstance(partitions_def, dg.DynamicPartitionsDefinition):
        return list(meshes)
    return [plan.dataset_recipe] if plan.dataset_recipe in partitions_def.get_partition_keys() else []


def run_demo(plan: DemoPlan, progress: bool = True, log_level: str = "CRITICAL") -> DemoReport:
    """Run the plan on the instance under ``DAGSTER_HOME``; see the module docstring for the steps."""
    from pipelines.commands import ensure_dagster_home

    ensure_dagster_home()
    import dagster as dg
    from tqdm import tqdm

    from affordgen_ops.meshes.catalog import entry_hash, resolve_key
    from affordgen_ops.task_source import source_entry
    from assets.task_assets import CORRESPONDENCE_STAGE, SOURCE_STAGE
    from assets.trajectories import TRAJECTORIES_STAGE
    from pipelines.commands import sync_partitions
    from pipelines.definitions import defs
    from pipelines.jobs import SOURCE_JOB, category_job_name, trajectories_job_name

    start = time.monotonic()
    instance = dg.DagsterInstance.get()
    library = Path(defs.resources["mesh_library"].root)
    storage = defs.resources["storage"]  # a folder or a URL (docs/scale.md, "Shared storage")
    tasks = [TASKS[t] for t in plan.tasks]
    categories = sorted({t.category for t in tasks})
    keys = sync_partitions(instance, library, categories)
    chosen = {t.name: choose_meshes(keys[t.category], t.category, plan.meshes(t.name),
                                    training=t.name in plan.downstream_tasks) for t in tasks}
    graph = defs.resolve_asset_graph()
    downstream = [(t, dg.AssetKey([t.key_prefix, s])) for t in tasks if t.name in plan.downstream_tasks
                  for s in DOWNSTREAM_STAGES]
    report = DemoReport(plan, rows={t.name: TaskRow(t.name) for t in tasks})
    mesh_work = {(t.category, m) for t in tasks for m in chosen[t.name]}
    total = len(tasks) + len(mesh_work) + sum(len(chosen[t.name]) for t in tasks) + len(downstream)
    bar = tqdm(total=total, desc="demo", unit="run", disable=not progress, file=sys.stderr)
    runner = _Runner(instance, defs, report, log_level, bar)
    source_failed: set[str] = set()

    for task in tasks:  # 1. sources, with recorded demonstrations
        row = report.rows[task.name]
        label = f"{SOURCE_STAGE}/{task.name}"
        try:
            digest = entry_hash(source_entry(task, library))
        except Exception as exc:  # the run itself reports a missing source in one line
            digest = f"missing: {exc}"
        recorded = int(_latest_metadata(instance, dg.AssetKey(SOURCE_STAGE), task.name).get("episodes", 0))
        enough = recorded >= plan.source_episodes  # then 0: keep them (re-run only when stale)
        failures = len(report.failed)
        row.seconds += runner.run(
            label, SOURCE_JOB, task.name, [dg.AssetKey(SOURCE_STAGE)], digest, force=not enough,
            ops={SOURCE_STAGE: {"config": {"episodes": 0 if enough else plan.source_episodes, "seed": plan.seed,
                                           "point_clouds": plan.clouds_for(task.name)}}})
        if len(report.failed) > failures:
            source_failed.add(task.name)
        row.source_demos = int(_latest_metadata(instance, dg.AssetKey(SOURCE_STAGE), task.name).get("episodes", 0))
        row.files.append(storage.location(SOURCE_STAGE, task.name, None, "demos"))
        bar.update(1)

    for category, mesh in sorted(mesh_work):  # 2. canonical meshes and correspondences of the chosen meshes
        wanted = [t for t in tasks if t.category == category and mesh in chosen[t.name]]
        selection = [dg.AssetKey([category, "canonical_meshes"])] + [
            dg.AssetKey([t.key_prefix, CORRESPONDENCE_STAGE]) for t in wanted if t.name not in source_failed]
        seconds = runner.run(f"{category}/{mesh}", category_job_name(category), mesh, selection,
                             entry_hash(resolve_key(library, category, mesh)))
        bar.update(1)
        for t in wanted:
            report.rows[t.name].seconds += seconds / len(wanted)

    for task in tasks:  # 3. simulation-checked demonstrations
        row = report.rows[task.name]
        key = dg.AssetKey([task.key_prefix, TRAJECTORIES_STAGE])
        poses = plan.poses_for(task.name)
        for mesh in chosen[task.name]:
            bar.set_postfix_str(f"{task.key_prefix}/{mesh}")
            if task.name in source_failed:
                bar.update(1)
                continue
            digest = entry_hash(resolve_key(library, task.category, mesh))
            settings = {"poses": poses, "seed": plan.seed}
            row.seconds += runner.run(
                f"{task.key_prefix}/{TRAJECTORIES_STAGE}/{mesh}", trajectories_job_name(task.category), mesh, [key],
                digest, ops={f"{task.key_prefix}__{TRAJECTORIES_STAGE}": {"config": settings}}, settings=settings)
            bar.update(1)
            meta = _latest_metadata(instance, key, mesh)
            if meta:
                row.meshes.append(mesh)
                row.attempts += int(meta.get("attempts", 0))
                row.successes += int(meta.get("successes", 0))
        row.files.append(storage.location(TRAJECTORIES_STAGE, task.key_prefix))

    for task, key in downstream:  # 4. every later stage the code location has
        name = "/".join(key.path)
        if not graph.has(key):
            report.stages.append((name, "-", "not in the code location yet", ""))
            bar.update(1)
            continue
        stage = key.path[-1]
        config = plan.stage_config.get(stage)
        ops = {"__".join(key.path): {"config": dict(config)}} if config else None
        for partition in _downstream_partitions(graph, key, plan, report.rows[task.name].meshes):
            failures = len(report.failed)
            seconds = runner.run(f"{name}/{partition or ''}", ASSET_JOB, partition, [key], None, ops=ops)
            report.rows[task.name].seconds += seconds
            status = "failed" if len(report.failed) > failures else ("ran" if seconds else "up to date")
            meta = _latest_metadata(instance, key, partition)
            detail = ", ".join(f"{k} {v}" for k, v in meta.items()
                               if isinstance(v, int | float | str) and len(str(v)) < 60)[:160]
            report.stages.append((name, partition or "-", status, detail))
        bar.update(1)
    bar.close()
    report.seconds = time.monotonic() - start
    return report


def summary_markdown(report: DemoReport) -> str:
    """The closing table: one row per task, then one per later stage."""
    lines = [f"## make demo ({report.plan.name} plan): {report.ran} runs, {report.skipped} up to date, "
             f"{len(report.failed)} failed, {report.seconds:.0f} s", "",
             "| task | source demos | meshes | demonstrations (successes / attempts) | yield | time (s) | files |",
             "| --- | ---: | --- | ---: | ---: | ---: | --- |"]
    for row in report.rows.values():
        rate = f"{row.successes / row.attempts:.0%}" if row.attempts else "-"
        lines.append(f"| {row.task} | {row.source_demos} | {', '.join(row.meshes) or '-'} | "
                     f"{row.successes} / {row.attempts} | {rate} | {row.seconds:.0f} | {'<br>'.join(row.files)} |")
    rows = report.rows.values()
    total_s, total_a = sum(r.successes for r in rows), sum(r.attempts for r in rows)
    lines.append(f"| **all** | {sum(r.source_demos for r in rows)} | | {total_s} / {total_a} | "
                 f"{(total_s / total_a if total_a else 0):.0%} | {sum(r.seconds for r in rows):.0f} | |")
    if report.stages:
        lines += ["", "| later stage | partition | status | metadata |", "| --- | --- | --- | --- |"]
        lines += [f"| {a} | {p} | {s} | {d} |" for a, p, s, d in report.stages]
    if report.failed:
        lines += ["", "Failed:"] + [f"- {label}: {line}" for label, line in report.failed]
    return "\n".join(lines)


def print_summary(report: DemoReport) -> None:
    print(summary_markdown(report))
