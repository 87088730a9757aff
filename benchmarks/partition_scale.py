"""How the Dagster graph itself scales with the number of dynamic partitions, as a markdown table.

    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/partition_scale.py --counts 1000 10000 [100000]

Each count runs in its own process on its own throwaway ``DAGSTER_HOME`` (the default instance: SQLite
files, the queued run coordinator, no daemon running), with a cheap dynamically partitioned asset defined
here (``bench/mesh_asset``, partitions ``bench_meshes``), so only Dagster's own bookkeeping is timed:

1. **register**: ``instance.add_dynamic_partitions`` in chunks of ``--chunk`` (500, the project's
   ``AFFORDGEN_SENSOR_CHUNK`` default in ``pipelines/sensors.py``); total, and the last chunk alone.
2. **sensor tick**, on top of the registered partitions, a sensor shaped like the project's library sensor
   (reads every known key of the partitions definition, adds the chunk's new keys, one ``RunRequest`` per
   new key with a ``run_key``): (a) the sensor function evaluated with ``build_sensor_context`` against the
   instance, and (b) one whole tick of the sensor daemon (``execute_sensor_iteration``, the code served over
   gRPC as ``dagster dev`` serves it): the function in the code server, the partitions added, the run keys
   checked and ``--chunk`` runs created and queued.
3. **backfill**: the ``launchPartitionBackfill`` GraphQL mutation the UI's "Materialize all" sends
   (``allPartitions``), timed until the backfill is registered (no run is executed).
4. **UI**: the asset page's GraphQL queries as the UI (dagster-webserver's bundle) writes them, through
   ``dagster_graphql``'s in-process executor on the same workspace: ``PartitionHealthQuery`` (the partition
   bar: every key and its status), ``AssetGraphLiveQuery`` (the partition counts), and the definition query.
   The median of ``--repeat`` requests; the partition bar's JSON size too. ``--materialized`` of the
   partitions (10 %) are first given a materialization (runless events), so the statuses are not all empty.

Peak memory is the largest resident set of the benchmark process plus its children (the gRPC code server),
sampled every 0.1 s.

``--postgres`` runs the same on a PostgreSQL instance instead (run, event and schedule storage in
dagster-postgres, as ``deploy/dask/dagster.yaml`` has it): each count gets a database of its own on the
server, created before and dropped after. Without a URL it is the one-machine deployment's server, which
``scripts/dask_local.sh up 0`` starts (PostgreSQL and the Dask scheduler, no workers)::

    scripts/dask_local.sh up 0
    OMP_NUM_THREADS=1 nice .venv/bin/python benchmarks/partition_scale.py --counts 1000 10000 --postgres
    scripts/dask_local.sh down
"""


import argparse
import contextlib
import json
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import dagster as dg

PARTITIONS_NAME = "bench_meshes"
ASSET_KEY = dg.AssetKey(["bench", "mesh_asset"])
SENSOR_NAME = "bench_library_sensor"
JOB_NAME = "bench_mesh_job"
#: The keys the "library" holds beyond the registered ones start at this env var's value (the tick's cursor).
START_ENV = "PARTITION_SCALE_START"
CHUNK_ENV = "PARTITION_SCALE_CHUNK"
RESULT_PREFIX = "partition_scale result: "  # the child's stdout also carries the code server's log lines
#: The one-machine deployment's server (``scripts/dask_local.sh``: role ``dagster``, ``AFFORDGEN_PG_PORT``).
DEPLOYMENT_PG_URL = f"postgresql+psycopg2://dagster@127.0.0.1:{os.environ.get('AFFORDGEN_PG_PORT', '55432')}/dagster"

bench_partitions = dg.DynamicPartitionsDefinition(name=PARTITIONS_NAME)


def mesh_key(i: int) -> str:
    return f"mesh_{i:07d}"


@dg.asset(key=ASSET_KEY, partitions_def=bench_partitions)
def mesh_asset(context: dg.AssetExecutionContext) -> None:
    """Does nothing: the benchmark times the graph, not the work."""
    context.log.info(context.partition_key)


bench_job = dg.define_asset_job(JOB_NAME, selection=[ASSET_KEY])


@dg.sensor(name=SENSOR_NAME, job=bench_job, minimum_interval_seconds=30,
           default_status=dg.DefaultSensorStatus.RUNNING)
def bench_library_sensor(context: dg.SensorEvaluationContext) -> dg.SensorResult:
    """The project's library sensor without the file hashing: a cursor, every known key, a chunk of new ones."""
    start = int(context.cursor) if context.cursor else int(os.environ.get(START_ENV, "0"))
    chunk = int(os.environ.get(CHUNK_ENV, "500"))
    known = set(context.instance.get_dynamic_partitions(PARTITIONS_NAME))
    scanned = [mesh_key(i) for i in range(start, start + chunk)]
    to_add = [k for k in scanned if k not in known]
    return dg.SensorResult(
        run_requests=[dg.RunRequest(run_key=f"{k}:0", partition_key=k) for k in scanned],
        dynamic_partitions_requests=[bench_partitions.build_add_request(to_add)] if to_add else [],
        cursor=str(start + chunk),
    )


defs = dg.Definitions(assets=[mesh_asset], jobs=[bench_job], sensors=[bench_library_sensor])

# The queries below are the UI's own (dagster-webserver's bundle), trimmed of fields about checks/owners.
PARTITION_HEALTH_QUERY = """
query PartitionHealthQuery($assetKey: AssetKeyInput!) {
  assetNodeOrError(assetKey: $assetKey) {
    ... on AssetNode {
      id
      partitionKeysByDimension { name type partitionKeys }
      assetPartitionStatuses {
        ... on DefaultPartitionStatuses { materializedPartitions materializingPartitions failedPartitions }
      }
    }
  }
}
"""
ASSET_LIVE_QUERY = """
query AssetGraphLiveQuery($assetKeys: [AssetKeyInput!]!) {
  assetNodes(assetKeys: $assetKeys, loadMaterializations: true) {
    id
    assetKey { path }
    assetMaterializations(limit: 1) { timestamp runId stepKey }
    partitionStats { numMaterialized numMaterializing numPartitions numFailed }
  }
  assetsLatestInfo(assetKeys: $assetKeys) {
    id
    unstartedRunIds
    inProgressRunIds
    latestRun { id status startTime endTime }
  }
}
"""
ASSET_DEFINITION_QUERY = """
query AssetViewDefinitionQuery($assetKey: AssetKeyInput!) {
  assetOrError(assetKey: $assetKey) {
    ... on Asset {
      id
      assetMaterializations(limit: 1) { timestamp runId }
      definition {
        id
        groupName
        isExecutable
        partitionDefinition { description dimensionTypes { type dynamicPartitionsDefinitionName } }
        partitionKeysByDimension { name }
      }
    }
  }
}
"""
LAUNCH_BACKFILL_MUTATION = """
mutation LaunchPartitionBackfill($backfillParams: LaunchBackfillParams!) {
  launchPartitionBackfill(backfillParams: $backfillParams) {
    __typename
    ... on LaunchBackfillSuccess { backfillId }
    ... on PythonError { message }
  }
}
"""


class PeakMemory:
    """Largest resident set of this process and its children, sampled by a daemon thread."""

    def __init__(self, interval_s: float = 0.1) -> None:
        import psutil

        self._proc = psutil.Process()
        self._interval = interval_s
        self.peak_bytes = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _sample(self) -> int:
        total = 0
        for p in [self._proc, *self._proc.children(recursive=True)]:
            with contextlib.suppress(Exception):  # a child that just exited
                total += p.memory_info().rss
        return total

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak_bytes = max(self.peak_bytes, self._sample())
            self._stop.wait(self._interval)

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return self.peak_bytes


def _graphql(context, query: str, variables: dict) -> tuple[float, dict]:
    from dagster_graphql.test.utils import execute_dagster_graphql

    start = time.perf_counter()
    result = execute_dagster_graphql(context, query, variables)
    return time.perf_counter() - start, result.data


def _progress(row: dict) -> None:
    print(f"  {row['partitions']:,}: " + ", ".join(f"{k} {v:.3g}" for k, v in row.items() if k != "partitions"),
          file=sys.stderr, flush=True)


def measure(count: int, chunk: int, tick_runs: int, materialized: float, materialized_max: int,
            repeat: int) -> dict[str, float | int | str]:
    """Every figure for one partition count, on a fresh instance (this process owns DAGSTER_HOME)."""
    from dagster._core.workspace.context import WorkspaceProcessContext, WorkspaceRequestContext
    from dagster._core.workspace.load_target import PythonFileTarget
    from dagster._daemon.sensor import execute_sensor_iteration

    memory = PeakMemory()
    row: dict[str, float | int | str] = {"partitions": count}
    instance = dg.DagsterInstance.get()

    keys = [mesh_key(i) for i in range(count)]
    start = time.perf_counter()
    last = 0.0
    for i in range(0, count, chunk):
        t = time.perf_counter()
        instance.add_dynamic_partitions(PARTITIONS_NAME, keys[i:i + chunk])
        last = time.perf_counter() - t
    row["register_s"] = time.perf_counter() - start
    row["register_last_chunk_s"] = last
    _progress(row)

    start = time.perf_counter()
    marked = keys[:: max(1, round(1 / materialized))][:materialized_max] if materialized > 0 else []
    for k in marked:  # SQLite has no batched event write: one transaction per event
        instance.report_runless_asset_event(dg.AssetMaterialization(ASSET_KEY, partition=k))
    row["materialized_setup_s"] = time.perf_counter() - start
    row["materialized"] = len(marked)
    _progress(row)

    os.environ[START_ENV] = str(count)
    os.environ[CHUNK_ENV] = str(chunk)  # the function alone: the project's chunk
    start = time.perf_counter()
    result = bench_library_sensor(dg.build_sensor_context(instance=instance, cursor=str(count),
                                                          sensor_name=SENSOR_NAME, definitions=defs))
    row["sensor_eval_s"] = time.perf_counter() - start
    assert len(result.run_requests) == chunk, len(result.run_requests)

    os.environ[CHUNK_ENV] = str(tick_runs)  # the daemon's tick creates one run per request: fewer of them
    start = time.perf_counter()
    target = PythonFileTarget(python_file=str(Path(__file__).resolve()), attribute="defs",
                              working_directory=None, location_name="partition_scale")
    with WorkspaceProcessContext(instance, target, version="") as process_context:
        row["code_location_load_s"] = time.perf_counter() - start
        _progress(row)
        logger = logging.getLogger("partition_scale")
        start = time.perf_counter()
        for _ in execute_sensor_iteration(process_context, logger, None, None):
            pass
        row["daemon_tick_s"] = time.perf_counter() - start
        row["daemon_tick_per_run_s"] = row["daemon_tick_s"] / tick_runs
        row["tick_runs_queued"] = instance.get_runs_count()
        _progress(row)
        registered = len(instance.get_dynamic_partitions(PARTITIONS_NAME))
        if registered != count + tick_runs or row["tick_runs_queued"] != tick_runs:
            ticks = instance.get_ticks(
                next(iter(s.instigator_origin_id for s in instance.all_instigator_state())), None, limit=1)
            raise RuntimeError(f"the daemon tick did not apply: {registered} partitions, "
                               f"{row['tick_runs_queued']} runs; tick {ticks[:1]}")

        def request() -> WorkspaceRequestContext:
            return process_context.create_request_context()

        elapsed, data = _graphql(request(), LAUNCH_BACKFILL_MUTATION, {"backfillParams": {
            "assetSelection": [{"path": ASSET_KEY.path}], "allPartitions": True}})
        outcome = data["launchPartitionBackfill"]
        if outcome["__typename"] != "LaunchBackfillSuccess":
            raise RuntimeError(f"backfill not launched: {outcome}")
        backfill = instance.get_backfill(outcome["backfillId"])
        assert backfill is not None
        row["backfill_launch_s"] = elapsed
        row["backfill_partitions"] = backfill.get_num_partitions(request()) or 0
        if row["backfill_partitions"] != count + tick_runs:
            raise RuntimeError(f"the backfill targets {row['backfill_partitions']} partitions, not {count + tick_runs}")

        variables_one = {"assetKey": {"path": ASSET_KEY.path}}
        for name, query, variables in (
            ("ui_partition_health_s", PARTITION_HEALTH_QUERY, variables_one),
            ("ui_live_s", ASSET_LIVE_QUERY, {"assetKeys": [{"path": ASSET_KEY.path}]}),
            ("ui_definition_s", ASSET_DEFINITION_QUERY, variables_one),
        ):
            times = []
            for _ in range(repeat):
                elapsed, data = _graphql(request(), query, variables)
                times.append(elapsed)
            row[name] = statistics.median(times)
            if name == "ui_partition_health_s":
                node = data["assetNodeOrError"]
                row["ui_health_json_mb"] = len(json.dumps(data)) / 1e6
                statuses = node["assetPartitionStatuses"]
                assert len(node["partitionKeysByDimension"][0]["partitionKeys"]) == count + tick_runs
                row["ui_materialized"] = len(statuses["materializedPartitions"])
                row["ui_materializing"] = len(statuses["materializingPartitions"])
    row["peak_rss_mb"] = memory.stop() / 2**20
    return row


COLUMNS = [
    ("partitions", "partitions", "{:,}"),
    ("register_s", "register (s)", "{:.2f}"),
    ("register_last_chunk_s", "last chunk of 500 (s)", "{:.3f}"),
    ("sensor_eval_s", "sensor function (s)", "{:.3f}"),
    ("daemon_tick_s", "daemon tick (s)", "{:.1f}"),
    ("daemon_tick_per_run_s", "of it per run (s)", "{:.2f}"),
    ("backfill_launch_s", "backfill launch (s)", "{:.2f}"),
    ("ui_partition_health_s", "UI partition bar (s)", "{:.2f}"),
    ("ui_health_json_mb", "its JSON (MB)", "{:.2f}"),
    ("ui_live_s", "UI counts (s)", "{:.2f}"),
    ("ui_definition_s", "UI definition (s)", "{:.2f}"),
    ("peak_rss_mb", "peak RSS (MiB)", "{:.0f}"),
]


@contextlib.contextmanager
def instance_yaml(home: Path, postgres_url: str | None, name: str):
    """Write ``home/dagster.yaml``: the default (SQLite) instance, or PostgreSQL in a database ``name`` of its
    own on ``postgres_url``'s server, dropped when the block ends."""
    if postgres_url is None:
        (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
        yield
        return
    import psycopg2
    from sqlalchemy.engine import make_url

    server = make_url(postgres_url)
    admin = server.set(drivername="postgresql").render_as_string(hide_password=False)

    def run_sql(statement: str) -> None:
        connection = psycopg2.connect(admin)
        connection.autocommit = True  # CREATE / DROP DATABASE refuse to run in a transaction
        try:
            with connection.cursor() as cursor:
                cursor.execute(statement)
        finally:
            connection.close()

    run_sql(f'DROP DATABASE IF EXISTS "{name}"')
    run_sql(f'CREATE DATABASE "{name}"')
    url = server.set(database=name).render_as_string(hide_password=False)
    (home / "dagster.yaml").write_text(f"storage:\n  postgres:\n    postgres_url: {json.dumps(url)}\n"
                                       "telemetry:\n  enabled: false\n")
    try:
        yield
    finally:
        run_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def table(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(title for _, title, _ in COLUMNS) + " |",
             "| " + " | ".join("---:" for _ in COLUMNS) + " |"]
    for row in rows:
        lines.append("| " + " | ".join(fmt.format(row[key]) for key, _, fmt in COLUMNS) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--chunk", type=int, default=500, help="partitions per chunk and per sensor tick")
    parser.add_argument("--tick-runs", type=int, default=25, help="run requests in the daemon's tick")
    parser.add_argument("--materialized", type=float, default=0.1, help="share of partitions given a materialization")
    parser.add_argument("--materialized-max", type=int, default=1000, help="at most this many materializations")
    parser.add_argument("--repeat", type=int, default=3, help="requests per UI query (the median is printed)")
    parser.add_argument("--postgres", nargs="?", const=DEPLOYMENT_PG_URL, metavar="URL",
                        help="a PostgreSQL instance instead of SQLite, one database per count on this server "
                             f"(default: {DEPLOYMENT_PG_URL}, scripts/dask_local.sh up 0)")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # internal: measure one count, print JSON
    args = parser.parse_args()

    if args.one is not None:
        row = measure(args.one, args.chunk, args.tick_runs, args.materialized, args.materialized_max, args.repeat)
        print(RESULT_PREFIX + json.dumps(row))
        return

    rows = []
    load = os.getloadavg()
    for count in args.counts:
        with tempfile.TemporaryDirectory(prefix="partition_scale_") as home, \
                instance_yaml(Path(home), args.postgres, f"partition_scale_{count}"):
            env = {**os.environ, "DAGSTER_HOME": home}
            start = time.perf_counter()
            out = subprocess.run([sys.executable, __file__, "--one", str(count), "--chunk", str(args.chunk),
                                  "--tick-runs", str(args.tick_runs), "--materialized", str(args.materialized),
                                  "--materialized-max", str(args.materialized_max), "--repeat", str(args.repeat)],
                                 env=env, check=True, stdout=subprocess.PIPE, text=True)
            row = json.loads(next(line for line in out.stdout.splitlines() if line.startswith(RESULT_PREFIX))
                             [len(RESULT_PREFIX):])
            row["wall_s"] = time.perf_counter() - start
            rows.append(row)
            print(f"{count:,} partitions: {json.dumps(row)}", file=sys.stderr, flush=True)
    print(table(rows))
    print()
    def listed(key: str, fmt: str) -> str:
        return ", ".join(fmt.format(r[key]) for r in rows)

    print(f"load average before {load[0]:.2f}, after {os.getloadavg()[0]:.2f}; {os.cpu_count()} cores; "
          f"dagster {dg.__version__}; {'PostgreSQL' if args.postgres else 'SQLite'} instance; "
          "the tick's runs queued, not launched; "
          f"{listed('materialized', '{:,}')} partitions materialised beforehand "
          f"({listed('materialized_setup_s', '{:.1f}')} s of runless events); "
          f"the daemon's tick: {args.tick_runs} run requests; "
          f"code location load {listed('code_location_load_s', '{:.1f}')} s; "
          f"wall per count {listed('wall_s', '{:.0f}')} s")


if __name__ == "__main__":
    main()
