"""``affordgen pipeline ...``: register the library's partitions and materialise them on a Dagster instance.

These commands drive the real code location on the instance under ``DAGSTER_HOME`` (the project's
``.dagster_home`` when unset), so every run shows in ``dagster dev`` afterwards. Partitions whose
mesh content and code version are unchanged since their last successful materialisation are skipped.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from affordgen_ops.conventions import CATEGORIES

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


def sync_partitions(instance, library: Path, categories: list[str]) -> dict[str, list[str]]:  # noqa: ANN001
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


def _is_up_to_date(instance, asset_keys, partition: str, content_hash: str, code_versions: dict) -> bool:  # noqa: ANN001
    import dagster as dg

    for asset_key in asset_keys:
        records = instance.fetch_materializations(
            dg.AssetRecordsFilter(asset_key=asset_key, asset_partitions=[partition]), limit=1
        ).records
        if not records:
            return False
        materialization = records[0].asset_materialization
        recorded = materialization.metadata.get("content_hash")
        if recorded is None or recorded.value != content_hash:
            return False
        version = materialization.tags.get("dagster/code_version") if materialization.tags else None
        if version is not None and version != code_versions.get(asset_key):
            return False
    return True


def _failure_line(result) -> str:  # noqa: ANN001
    for event in result.all_events:
        if event.is_step_failure and event.step_failure_data and event.step_failure_data.error:
            error = event.step_failure_data.error
            user_message = event.step_failure_data.user_failure_data
            if user_message is not None and user_message.description:
                return user_message.description
            return error.message.strip().splitlines()[-1]
    return "run failed"


def run_pipeline(categories: list[str], force: bool = False, progress: bool = True) -> RunSummary:
    """Materialise every partition of each category's job, one run per partition, skipping cached ones."""
    ensure_dagster_home()
    import dagster as dg
    from tqdm import tqdm

    from affordgen_ops.meshes.catalog import entry_hash, resolve_key
    from pipelines.definitions import defs
    from pipelines.jobs import category_job_name

    instance = dg.DagsterInstance.get()
    library = Path(defs.resources["mesh_library"].root)
    keys_by_category = sync_partitions(instance, library, categories)
    summary = RunSummary()
    work = [(c, k) for c in categories for k in keys_by_category[c]]
    graph = defs.resolve_asset_graph()
    bar = tqdm(work, desc="materialising", unit="mesh", disable=not progress, file=sys.stderr)
    for category, key in bar:
        bar.set_postfix_str(f"{category}/{key}")
        job = defs.resolve_job_def(category_job_name(category))
        asset_keys = [k for k in job.asset_layer.executable_asset_keys]
        code_versions = {k: graph.get(k).code_version for k in asset_keys}
        digest = entry_hash(resolve_key(library, category, key))
        if not force and _is_up_to_date(instance, asset_keys, key, digest, code_versions):
            summary.skipped.append(f"{category}/{key}")
            continue
        result = job.execute_in_process(partition_key=key, instance=instance, raise_on_error=False)
        if result.success:
            summary.succeeded.append(f"{category}/{key}")
        else:
            summary.failed.append((f"{category}/{key}", _failure_line(result)))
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
    summary = run_pipeline(args.category, force=args.force, progress=not args.no_progress)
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
    categories = dict(nargs="*", default=list(CATEGORIES), choices=list(CATEGORIES), metavar="CATEGORY")

    sync = commands.add_parser("sync", help="register a partition for every mesh file")
    sync.add_argument("--category", **categories)
    sync.set_defaults(func=_cmd_sync)

    run = commands.add_parser("run", help="materialise every partition (skipping unchanged ones)")
    run.add_argument("--category", **categories)
    run.add_argument("--force", action="store_true", help="re-run partitions that are up to date")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)
