"""One sensor per category: watches the mesh library, adds partitions, runs only what is new or changed.

The cursor keeps a scan position and one small fingerprint per file (size, mtime, content hash), so a
tick hashes at most ``AFFORDGEN_SENSOR_CHUNK`` files and a library of tens of thousands never times
out. Runs carry ``run_key = <key>:<hash>``: the same bytes never run twice, even after a cursor reset.
"""


import json
import os

import dagster as dg
from dagster._core.definitions.unresolved_asset_job_definition import UnresolvedAssetJobDefinition

from affordgen_ops.meshes.catalog import ScanState, scan_chunk
from pipelines.partitions import mesh_partitions
from pipelines.resources import MeshLibrary

DEFAULT_CHUNK = 500


def build_mesh_library_sensor(category: str, job: UnresolvedAssetJobDefinition) -> dg.SensorDefinition:
    partitions = mesh_partitions(category)

    @dg.sensor(
        name=f"{category}_mesh_library_sensor",
        job=job,
        minimum_interval_seconds=30,
        default_status=dg.DefaultSensorStatus.STOPPED,
        description=f"Adds a partition for each new {category} mesh file and runs it; re-runs changed files.",
    )
    def mesh_library_sensor(context: dg.SensorEvaluationContext, mesh_library: MeshLibrary) -> dg.SensorResult:
        state = ScanState.from_json(json.loads(context.cursor) if context.cursor else None)
        chunk = int(os.environ.get("AFFORDGEN_SENSOR_CHUNK", DEFAULT_CHUNK))
        scan = scan_chunk(mesh_library.path, category, state, chunk_size=chunk)
        known = set(context.instance.get_dynamic_partitions(partitions.name))
        to_add = sorted({entry.key for entry, _ in scan.new if entry.key not in known})
        run_requests = [
            dg.RunRequest(
                run_key=f"{entry.key}:{digest}",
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
