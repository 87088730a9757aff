"""One sensor per category: watches the mesh library, adds partitions, runs only what is new or changed.

The cursor keeps a scan position and one small fingerprint per file (size, mtime, content hash), so a
tick hashes at most ``AFFORDGEN_SENSOR_CHUNK`` files and a library of tens of thousands never times
out. Runs carry ``run_key = <key>:<hash>``: the same bytes never run twice, even after a cursor reset.

A mesh run reads its tasks' ``source_demos`` partitions. Switched on over a fresh storage root, the
sensor therefore first requests those (``source_demos_job``, default config: the source mesh and points)
and leaves its cursor where it was; once they are materialised, the next tick runs the meshes.
"""


import json
import os

import dagster as dg
from dagster._core.definitions.unresolved_asset_job_definition import UnresolvedAssetJobDefinition

from affordgen_ops.conventions import TASKS
from affordgen_ops.meshes.catalog import ScanState, scan_chunk
from assets.partitions import mesh_partitions
from assets.task_assets import SOURCE_STAGE
from pipelines.jobs import SOURCE_JOB
from pipelines.resources import MeshLibrary

DEFAULT_CHUNK = 500


def missing_sources(instance: dg.DagsterInstance, category: str) -> list[str]:
    """The tasks on ``category``'s meshes whose ``source_demos`` partition was never materialised."""
    tasks = [t.name for t in TASKS.values() if t.category == category]
    if not tasks:
        return []
    done = instance.get_materialized_partitions(dg.AssetKey(SOURCE_STAGE))
    return [t for t in tasks if t not in done]


def _source_requests(context: dg.SensorEvaluationContext, tasks: list[str]) -> dg.SensorResult:
    """Materialise the missing sources first; the mesh files wait (cursor unchanged) and run on a later tick."""
    context.log.info(f"waiting for {', '.join(f'source_demos/{t}' for t in tasks)} before running meshes")
    return dg.SensorResult(
        run_requests=[dg.RunRequest(run_key=f"source:{task}", job_name=SOURCE_JOB, partition_key=task,
                                    tags={"affordgen/reason": "a mesh run needs this task's source"})
                      for task in tasks],
        cursor=context.cursor,
    )


def build_mesh_library_sensor(category: str, job: UnresolvedAssetJobDefinition,
                              source_job: UnresolvedAssetJobDefinition) -> dg.SensorDefinition:
    partitions = mesh_partitions(category)

    @dg.sensor(
        name=f"{category}_mesh_library_sensor",
        jobs=[job, source_job],
        minimum_interval_seconds=30,
        default_status=dg.DefaultSensorStatus.STOPPED,
        description=f"Adds a partition for each new {category} mesh file and runs `{job.name}` on it; re-runs "
        f"changed files. On a fresh instance it first materialises the `source_demos` partitions of the tasks "
        f"on {category} meshes (their mesh runs read them) and runs the meshes once those exist.",
    )
    def mesh_library_sensor(context: dg.SensorEvaluationContext, mesh_library: MeshLibrary) -> dg.SensorResult:
        waiting = missing_sources(context.instance, category)
        if waiting:
            return _source_requests(context, waiting)
        state = ScanState.from_json(json.loads(context.cursor) if context.cursor else None)
        chunk = int(os.environ.get("AFFORDGEN_SENSOR_CHUNK", DEFAULT_CHUNK))
        scan = scan_chunk(mesh_library.path, category, state, chunk_size=chunk)
        known = set(context.instance.get_dynamic_partitions(partitions.name))
        to_add = sorted({entry.key for entry, _ in scan.new if entry.key not in known})
        run_requests = [
            dg.RunRequest(
                run_key=f"{entry.key}:{digest}",
                job_name=job.name,
                partition_key=entry.key,
                tags={"affordgen/mesh_file": entry.relative_path, "affordgen/content_hash": digest},
            )
            for entry, digest in scan.new + scan.changed
        ]
        if scan.removed:
            context.log.warning(f"{len(scan.removed)} {category} mesh files are gone: {', '.join(scan.removed[:10])}")
        cursor = json.dumps(scan.state.to_json(), separators=(",", ":"))
        if not run_requests and not to_add:
            return dg.SensorResult(
                skip_reason=f"scanned {scan.scanned} of {scan.total} {category} files: nothing new", cursor=cursor
            )
        return dg.SensorResult(
            run_requests=run_requests,
            dynamic_partitions_requests=[partitions.build_add_request(to_add)] if to_add else [],
            cursor=cursor,
        )

    return mesh_library_sensor
