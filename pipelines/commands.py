"""``affordgen pipeline ...``: register the library's partitions and materialise them on a Dagster instance.

These commands drive the real code location on the instance under ``DAGSTER_HOME`` (the project's
``.dagster_home`` when unset), so every run shows in ``dagster dev`` afterwards. A partition is skipped
when it is up to date: its last materialisation saw the same mesh content hash, came from the same
code version, and is newer than the materialisations of the parents it reads.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from affordgen_ops.conventions import CATEGORIES, TASKS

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

    def _latest(self, key: dg.AssetKey, partition: str) -> dg.EventLogRecord | None:
        import dagster as dg

        records = self.instance.fetch_materializations(
            dg.AssetRecordsFilter(asset_key=key, asset_partitions=[partition]), limit=1
        ).records
        return records[0] if records else None

    def _parent_partitions(self, key: dg.AssetKey, partition: str) -> list[tuple[dg.AssetKey, str]]:
        node = self.graph.get(key)
        parents = []
        for parent in node.parent_keys:
            parent_def = self.graph.get(parent).partitions_def
            if parent_def == node.partitions_def:
                parents.append((parent, partition))
            else:  # a task asset reading its own task's partition of source_demos
                parents.append((parent, next(t for t in TASKS if TASKS[t].key_prefix == key.path[0])))
        return parents

    def is_up_to_date(self, key: dg.AssetKey, partition: str, content_hash: str) -> bool:
        record = self._latest(key, partition)
        if record is None:
            return False
        materialization = record.asset_materialization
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


def _failure_line(result: dg.ExecuteInProcessResult) -> str:
    for event in result.all_events:
        if event.is_step_failure and event.step_failure_data and event.step_failure_data.error:
            user_message = event.step_failure_data.user_failure_data
            if user_message is not None and user_message.description:
                return user_message.description
            return event.step_failure_data.error.message.strip().splitlines()[-1]
    return "run failed"


def _execute(job: dg.JobDefinition, partition: str, instance: dg.DagsterInstance, selection: list[dg.AssetKey],
             label: str, summary: RunSummary, log_level: str, ops_config: dict | None = None) -> None:
    run_config: dict = {"loggers": {"console": {"config": {"log_level": log_level}}}}
    if ops_config:
        run_config["ops"] = ops_config
    result = job.execute_in_process(
        partition_key=partition, instance=instance, asset_selection=selection, raise_on_error=False,
        run_config=run_config,
    )
    if result.success:
        summary.succeeded.append(label)
    else:
        summary.failed.append((label, _failure_line(result)))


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
            job = defs.resolve_job_def(SOURCE_JOB)
            try:
                digest = entry_hash(source_entry(TASKS[key], library))
            except Exception as exc:  # a missing source is reported by the run itself
                digest = f"missing: {exc}"
        else:
            job = defs.resolve_job_def(category_job_name(category))
            digest = entry_hash(resolve_key(library, category, key))
        asset_keys = sorted(k for k in job.asset_layer.executable_asset_keys
                            if category is None or k.path[0] == category or k.path[0] in prefixes)
        if not force and all(freshness.is_up_to_date(k, key, digest) for k in asset_keys):
            summary.skipped.append(label)
            continue
        ops_config = {"source_demos": {"config": {"episodes": source_episodes}}} if category is None else None
        _execute(job, key, instance, asset_keys, label, summary, log_level, ops_config)
    return summary


def _cmd_sync(args: argparse.Namespace) -> int:
    ensure_dagster_home()
    import dagster as dg

    from pipelines.definitions import defs

    keys = sync_partitions(dg.DagsterInstance.get(), Path(defs.resources["mesh_library"].root), args.category)
    for category, category_keys in keys.items():
        print(f"{category}: {len(category_keys)} partitions")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    start = time.monotonic()
    summary = run_pipeline(args.category, tasks=args.task, force=args.force, progress=not args.no_progress,
                           log_level="INFO" if args.verbose else "CRITICAL", source_episodes=args.source_episodes)
    elapsed = time.monotonic() - start
    print(
        f"materialised {len(summary.succeeded)}, up to date {len(summary.skipped)}, "
        f"failed {len(summary.failed)} partitions in {elapsed:.1f} s (DAGSTER_HOME={os.environ['DAGSTER_HOME']})"
    )
    for name, line in summary.failed:
        print(f"  failed {name}: {line}", file=sys.stderr)
    return 1 if summary.failed else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("pipeline", help="run the Dagster pipeline on the mesh library")
    commands = parser.add_subparsers(dest="pipeline_command", required=True)
    categories = {"nargs": "*", "default": list(CATEGORIES), "choices": list(CATEGORIES), "metavar": "CATEGORY"}

    sync = commands.add_parser("sync", help="register a partition for every mesh file")
    sync.add_argument("--category", **categories)
    sync.set_defaults(func=_cmd_sync)

    run = commands.add_parser("run", help="materialise every partition (skipping up-to-date ones)")
    run.add_argument("--category", **categories)
    run.add_argument("--task", nargs="*", choices=list(TASKS), default=None,
                     help="limit the per-task stages to these tasks (default: every task of the categories)")
    run.add_argument("--force", action="store_true", help="re-run partitions that are up to date")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--source-episodes", type=int, default=0,
                     help="expert episodes to record per task source (0: source mesh and points only)")
    run.add_argument("--verbose", action="store_true", help="print the runs' INFO logs too")
    run.set_defaults(func=_cmd_run)
