"""``affordgen pipeline ...``: register the library's partitions and materialise them on a Dagster instance.

These commands drive the real code location on the instance under ``DAGSTER_HOME`` (the project's
``.dagster_home`` when unset), so every run shows in ``dagster dev`` afterwards. A partition is skipped
when it is up to date: its last materialisation saw the same mesh content hash, came from the same
code version, and is newer than the materialisations of the parents it reads.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from affordgen_ops.conventions import TASKS

if TYPE_CHECKING:
    import dagster as dg

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def ensure_dagster_home() -> Path:
    """Point ``DAGSTER_HOME`` at the project's folder when unset, creating it with a small dagster.yaml."""
    home = Path(os.environ.setdefault("DAGSTER_HOME", str(PROJECT_ROOT / ".dagster_home")))
    home.mkdir(parents=True, exist_ok=True)
    config = home / "dagster.yaml"
    if not config.exists():
        config.write_text("telemetry:\n  enabled: false\n")
    return home


@dataclass
class RunSummary:
    succeeded: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)


def sync_partitions(instance: dg.DagsterInstance, library: Path, categories: list[str]) -> dict[str, list[str]]:
    """Add a dynamic partition for every mesh file of the library; return the keys per category."""
    from affordgen_ops.conventions import partitions_def_name
    from affordgen_ops.meshes.catalog import list_meshes

    keys_by_category: dict[str, list[str]] = {}
    for category in categories:
        keys = [entry.key for entry in list_meshes(library, category)]
        name = partitions_def_name(category)
        known = set(instance.get_dynamic_partitions(name))
        new = [k for k in keys if k not in known]
        if new:
            instance.add_dynamic_partitions(name, new)
        keys_by_category[category] = keys
    return keys_by_category


class Freshness:
    """Decides whether an asset partition is up to date from the instance's materialisation records."""

    def __init__(self, instance: dg.DagsterInstance, defs: dg.Definitions) -> None:
        self.instance = instance
        self.graph = defs.resolve_asset_graph()

    def _latest(self, key: dg.AssetKey, partition: str | None) -> dg.EventLogRecord | None:
        import dagster as dg

        records = self.instance.fetch_materializations(
            dg.AssetRecordsFilter(asset_key=key, asset_partitions=[partition] if partition else None), limit=1
        ).records
        return records[0] if records else None

    def _parent_partitions(self, key: dg.AssetKey, partition: str | None) -> list[tuple[dg.AssetKey, str | None]]:
        """The parents' partitions a partition reads: the same key under the same partitions, its own task's
        partition of ``source_demos``, else (another partitioning) any partition of the parent."""
        node = self.graph.get(key)
        tasks = {t.key_prefix: t.name for t in TASKS.values()}
        parents: list[tuple[dg.AssetKey, str | None]] = []
        for parent in node.parent_keys:
            parent_def = self.graph.get(parent).partitions_def
            if parent_def is not None and parent_def == node.partitions_def:
                parents.append((parent, partition))
            elif parent.path == ["source_demos"] and key.path[0] in tasks:
                parents.append((parent, tasks[key.path[0]]))
            else:
                parents.append((parent, None))
        return parents

    def is_up_to_date(self, key: dg.AssetKey, partition: str | None, content_hash: str | None) -> bool:
        """Materialised from the same input (``content_hash``, when given), by the same code version, and
        after its parents' latest materialisations."""
        record = self._latest(key, partition)
        if record is None:
            return False
        materialization = record.asset_materialization
        if content_hash is not None:
            recorded = materialization.metadata.get("content_hash")
            if recorded is None or recorded.value != content_hash:
                return False
        tags = materialization.tags or {}
        if tags.get("dagster/code_version", self.graph.get(key).code_version) != self.graph.get(key).code_version:
            return False
        for parent, parent_partition in self._parent_partitions(key, partition):
            parent_record = self._latest(parent, parent_partition)
            if parent_record is None or parent_record.timestamp > record.timestamp:
                return False
        return True


def failure_line(result: dg.ExecutionResult) -> str:
    """The one line a failed run ends with: the step's ``dg.Failure`` description, else the error's last line."""
    for event in result.all_events:
        if event.is_step_failure and event.step_failure_data and event.step_failure_data.error:
            user_message = event.step_failure_data.user_failure_data
            if user_message is not None and user_message.description:
                return user_message.description
            return event.step_failure_data.error.message.strip().splitlines()[-1]
    return "run failed"


_failure_line = failure_line  # the name the tests knew


def code_location_origin():
    """The code location as ``dagster dev`` loads it from ``workspace.yaml`` (location ``affordgen``).

    Runs created with it carry the same repository label (``__repository__@affordgen``) as runs launched
    from the UI, so they show on the job's page and the Overview and re-execute from there.
    """
    from dagster._core.workspace.load import location_origins_from_yaml_paths

    (origin,) = location_origins_from_yaml_paths([str(PROJECT_ROOT / "workspace.yaml")])
    return origin


def launch_job_run(job_name: str, partition: str | None, instance: dg.DagsterInstance,
                   asset_selection: list[dg.AssetKey] | None = None, run_config: dict | None = None,
                   tags: dict[str, str] | None = None) -> dg.ExecutionResult:
    """Run one partition of a job of the code location, as an ordinary run of that job, and wait for it.

    The job is reconstructed from ``pipelines.definitions`` (so the multiprocess executor can run its
    steps in child processes), and the run records the code location's origin, like a run the UI
    launches. ``asset_selection`` runs a subset; None runs every asset of the job. ``partition`` None runs
    unpartitioned assets (the reports).
    """
    from dagster._core.definitions.reconstruct import ReconstructableJob, ReconstructableRepository
    from dagster._core.definitions.repository_definition import SINGLETON_REPOSITORY_NAME
    from dagster._core.execution.api import execute_run
    from dagster._core.remote_origin import RemoteJobOrigin, RemoteRepositoryOrigin

    # Dagster keeps the last job definition it reconstructed in a process-wide one-entry cache; a process
    # that rebuilt ``pipelines.definitions.defs`` since (a notebook, the tests) must not get the old one.
    ReconstructableJob.get_definition.cache_clear()
    ReconstructableJob.get_repository_definition.cache_clear()
    recon_job = ReconstructableRepository.for_module(
        "pipelines.definitions", "defs", str(PROJECT_ROOT)).get_reconstructable_job(job_name)
    job_def = recon_job.get_definition()
    selection = frozenset(asset_selection) if asset_selection else None
    if selection is not None and selection == frozenset(job_def.asset_layer.executable_asset_keys):
        selection = None  # the whole job: the run's snapshot is the job's own
    if selection is not None:
        recon_job = recon_job.get_subset(asset_selection=selection)
    repository = RemoteRepositoryOrigin(code_location_origin(), SINGLETON_REPOSITORY_NAME)
    run = instance.create_run_for_job(
        job_def=job_def,
        run_config=run_config,
        tags={**(job_def.get_tags_for_partition_key(partition, selection) if partition is not None else {}),
              **(tags or {})},
        asset_selection=selection,
        remote_job_origin=RemoteJobOrigin(repository, job_name),
        job_code_origin=recon_job.get_python_origin(),
    )
    return execute_run(recon_job, run, instance, raise_on_error=False)


def _execute(job_name: str, partition: str, instance: dg.DagsterInstance, selection: list[dg.AssetKey],
             label: str, summary: RunSummary, log_level: str, ops_config: dict | None = None) -> None:
    run_config: dict = {"loggers": {"console": {"config": {"log_level": log_level}}}}
    if ops_config:
        run_config["ops"] = ops_config
    result = launch_job_run(job_name, partition, instance, selection, run_config,
                            tags={"affordgen/launched_by": "affordgen pipeline run"})
    if result.success:
        summary.succeeded.append(label)
    else:
        summary.failed.append((label, failure_line(result)))


def run_pipeline(categories: list[str], tasks: list[str] | None = None, force: bool = False,
                 progress: bool = True, log_level: str = "CRITICAL", source_episodes: int = 0) -> RunSummary:
    """Materialise each task's source, then every mesh partition of each category, skipping fresh ones.

    ``tasks`` limits the per-task stages (default: every task whose category is among ``categories``).
    Every event still goes to the instance (and the UI); ``log_level`` only filters the console, where
    by default only the closing summary speaks (a failed partition is one line there, no traceback).
    """
    ensure_dagster_home()
    import dagster as dg
    from tqdm import tqdm

    from affordgen_ops.meshes.catalog import entry_hash, resolve_key
    from affordgen_ops.task_source import source_entry
    from pipelines.definitions import SOURCE_JOB, defs
    from pipelines.jobs import category_job_name

    instance = dg.DagsterInstance.get()
    library = Path(defs.resources["mesh_library"].root)
    keys_by_category = sync_partitions(instance, library, categories)
    freshness = Freshness(instance, defs)
    summary = RunSummary()

    tasks = [TASKS[t] for t in tasks] if tasks is not None else [t for t in TASKS.values() if t.category in categories]
    prefixes = {t.key_prefix for t in tasks}
    work = [(None, t.name) for t in tasks] + [(c, k) for c in categories for k in keys_by_category[c]]
    bar = tqdm(work, desc="materialising", unit="partition", disable=not progress, file=sys.stderr)
    for category, key in bar:
        label = f"{category}/{key}" if category else f"source_demos/{key}"
        bar.set_postfix_str(label)
        if category is None:
            job_name = SOURCE_JOB
            try:
                digest = entry_hash(source_entry(TASKS[key], library))
            except Exception as exc:  # a missing source is reported by the run itself
                digest = f"missing: {exc}"
        else:
            job_name = category_job_name(category)
            digest = entry_hash(resolve_key(library, category, key))
        job = defs.resolve_job_def(job_name)
        asset_keys = sorted(k for k in job.asset_layer.executable_asset_keys
                            if category is None or k.path[0] == category or k.path[0] in prefixes)
        if not force and all(freshness.is_up_to_date(k, key, digest) for k in asset_keys):
            summary.skipped.append(label)
            continue
        ops_config = {"source_demos": {"config": {"episodes": source_episodes}}} if category is None else None
        _execute(job_name, key, instance, asset_keys, label, summary, log_level, ops_config)
    return summary
