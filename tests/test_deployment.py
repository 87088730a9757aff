"""Scale-out on real engines: a Postgres instance and a Dask cluster of separate worker processes.

The servers are real (``deployment_servers``): a throwaway PostgreSQL holds the instance's runs and
events, and ``dask scheduler`` / ``dask worker`` run from the command line as they would on other
machines. The executor is chosen by the environment (``AFFORDGEN_EXECUTOR=dask``), never by code.
"""

from __future__ import annotations

import collections
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import dagster as dg
import pytest
import yaml
from deployment_location import CATEGORY, FAULT_PARTITION, FAULT_STAGE, PARTS, RELEASE, SIGNALS
from deployment_servers import (
    BIN,
    REPO_ROOT,
    DaskCluster,
    start_dask_cluster,
    stop_process_group,
    wait_for,
    write_postgres_instance,
)

from pipelines.executors import DEFAULT_DASK_SCHEDULER, affordgen_executor, default_execution_config

LOCATION = REPO_ROOT / "tests" / "deployment_location.py"
BACKFILL_PARTITIONS = 8
WORKERS = 2


# --- the executor is the deployment's choice -------------------------------------------------------------


def test_the_environment_picks_the_executor_mode() -> None:
    assert default_execution_config({}) == {"multiprocess": {"max_concurrent": max(1, os.cpu_count() or 2)}}
    assert default_execution_config({"AFFORDGEN_DEPLOYMENT": "ci"}) == {"in_process": {}}
    assert default_execution_config({"AFFORDGEN_EXECUTOR": "dask"}) == {"dask": {"address": DEFAULT_DASK_SCHEDULER}}
    assert default_execution_config({"AFFORDGEN_EXECUTOR": "dask", "AFFORDGEN_DEPLOYMENT": "ci",
                                     "AFFORDGEN_DASK_SCHEDULER": "tcp://10.0.0.5:8786"}) == {
        "dask": {"address": "tcp://10.0.0.5:8786"}}
    with pytest.raises(dg.DagsterInvalidConfigError, match="celery"):
        default_execution_config({"AFFORDGEN_EXECUTOR": "celery"})


def test_run_config_overrides_the_deployments_mode(monkeypatch: pytest.MonkeyPatch) -> None:
    """Same schema in every mode: a Dask run's config (deploy/dask/run_config.yaml among them) is valid
    where the environment says multiprocess."""

    @dg.op
    def one() -> int:
        return 1

    @dg.job(executor_def=affordgen_executor({}))
    def job() -> None:
        one()

    for execution in ({"dask": {"address": "tcp://127.0.0.1:1"}}, {"in_process": {}}, {"multiprocess": {}}):
        assert dg.validate_run_config(job, {"execution": {"config": execution}})
    monkeypatch.setenv("AFFORDGEN_DASK_SCHEDULER", "tcp://127.0.0.1:8786")
    shipped = yaml.safe_load((REPO_ROOT / "deploy" / "dask" / "run_config.yaml").read_text())
    resolved = dg.validate_run_config(job, shipped)["execution"]["affordgen_executor"]
    assert resolved["dask"]["address"] == "tcp://127.0.0.1:8786"
    assert job.execute_in_process(run_config={"execution": {"config": {"in_process": {}}}}).success


# --- Postgres + Dask -------------------------------------------------------------------------------------


def _deployment(tmp_path: Path, url: str, library: Path | None = None) -> tuple[dict[str, str], Path, Path]:
    """The environment every process shares (the code, the storage root, the instance), and the instance."""
    home = write_postgres_instance(tmp_path / "dagster_home", url)
    storage = tmp_path / "storage"
    env = {**os.environ, "DAGSTER_HOME": str(home), "AFFORDGEN_STORAGE_ROOT": str(storage),
           "AFFORDGEN_EXECUTOR": "dask", "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    if library is not None:
        env["AFFORDGEN_MESH_LIBRARY"] = str(library)
    return env, home, storage


@pytest.fixture
def cluster_factory(tmp_path: Path):
    started: list[DaskCluster] = []

    def start(env: dict[str, str]) -> DaskCluster:
        cluster = start_dask_cluster(WORKERS, env, tmp_path / "dask")
        started.append(cluster)
        env["AFFORDGEN_DASK_SCHEDULER"] = cluster.address
        return cluster

    yield start
    for cluster in started:
        cluster.stop()


def _library(tmp_path: Path, count: int) -> tuple[Path, list[str]]:
    """``count`` mug files (the bundled five, repeated under new names, with their sidecars)."""
    bundled = sorted((REPO_ROOT / "data" / "meshes" / CATEGORY).glob("*.obj"))
    folder = tmp_path / "library" / CATEGORY
    folder.mkdir(parents=True)
    keys = []
    for i in range(count):
        source = bundled[i % len(bundled)]
        key = f"{CATEGORY}_{i:03d}"
        shutil.copyfile(source, folder / f"{key}.obj")
        shutil.copyfile(source.with_suffix(".json"), folder / f"{key}.json")
        keys.append(key)
    return tmp_path / "library", keys


def _materialisations(instance: dg.DagsterInstance, key: dg.AssetKey) -> list[dg.EventLogRecord]:
    return list(instance.fetch_materializations(key, limit=10_000).records)


def _step_events(instance: dg.DagsterInstance, run_id: str, kind: dg.DagsterEventType) -> list[dg.EventLogEntry]:
    return [e for e in instance.all_logs(run_id, of_type=kind)]


@pytest.mark.slow
def test_backfill_on_postgres_with_two_dask_workers(tmp_path: Path, postgres_url: str, cluster_factory) -> None:
    """A backfill of 8 canonical-mesh partitions, one run each, their steps on two Dask workers: every
    partition is materialised exactly once in the Postgres event log, none lost, none twice."""
    library, keys = _library(tmp_path, BACKFILL_PARTITIONS)
    env, home, storage = _deployment(tmp_path, postgres_url, library)
    cluster = cluster_factory(env)
    workers = cluster.worker_pids()
    with dg.DagsterInstance.from_config(str(home)) as instance:
        instance.add_dynamic_partitions(f"meshes_{CATEGORY}", keys)
        started = time.monotonic()
        log = tmp_path / "backfill.log"
        with open(log, "wb") as out:  # submits one run per partition, then records the backfill
            backfill_cli = subprocess.Popen(
                [str(BIN / "dagster"), "job", "backfill", "-f", str(LOCATION), "-j", f"{CATEGORY}_meshes_job",
                 "--partitions", ",".join(keys), "--noprompt"],
                env=env, cwd=REPO_ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            assert backfill_cli.wait(timeout=240) == 0, log.read_text()[-3000:]
            (backfill,) = instance.get_backfills()

            def finished() -> list[dg.DagsterRun] | None:
                runs = instance.get_runs(dg.RunsFilter(tags={"dagster/backfill": backfill.backfill_id}))
                return runs if len(runs) == len(keys) and all(r.is_finished for r in runs) else None

            runs = wait_for(finished, 120, f"the {len(keys)} runs of backfill {backfill.backfill_id}")
        finally:
            stop_process_group(backfill_cli)  # the CLI's code server outlives it, holding the runs' processes
        elapsed = time.monotonic() - started
        print(f"backfill of {len(keys)} partitions on {WORKERS} Dask workers: {elapsed:.1f} s")
        failed = {r.tags["dagster/partition"]: r.status for r in runs if r.status != dg.DagsterRunStatus.SUCCESS}
        assert not failed, failed
        assert collections.Counter(r.tags["dagster/partition"] for r in runs) == dict.fromkeys(keys, 1)

        records = _materialisations(instance, dg.AssetKey([CATEGORY, "canonical_meshes"]))
        per_partition = collections.Counter(r.partition_key for r in records)
        assert per_partition == dict.fromkeys(keys, 1), per_partition  # none lost, none twice
        assert {r.run_id for r in records} == {r.run_id for r in runs}
        # Every step ran in a Dask worker process, and both workers took some.
        step_pids = {e.dagster_event.pid for r in runs
                     for e in _step_events(instance, r.run_id, dg.DagsterEventType.STEP_SUCCESS)}
        assert step_pids <= set(workers.values()), (step_pids, workers)
        assert len(step_pids) == WORKERS, (step_pids, workers)
        for key in keys:
            assert (storage / "canonical_meshes" / CATEGORY / key / "mesh.obj").is_file()


@pytest.mark.slow
def test_killed_worker_mid_step_reruns_elsewhere_and_leaves_whole_output(tmp_path: Path, postgres_url: str,
                                                                        cluster_factory) -> None:
    """SIGKILL the worker process in the middle of a step (inside its atomic output folder): Dask runs the
    task again on the other worker, the run succeeds, and the output is whole; until then it is absent."""
    env, home, storage = _deployment(tmp_path, postgres_url)
    cluster = cluster_factory(env)
    workers = cluster.worker_pids()
    signals = storage / SIGNALS
    target = storage / FAULT_STAGE / FAULT_PARTITION
    log = tmp_path / "materialize.log"
    with open(log, "wb") as out:
        materialize = subprocess.Popen(
            [str(BIN / "dagster"), "asset", "materialize", "-f", str(LOCATION), "--select", FAULT_STAGE,
             "--partition", FAULT_PARTITION],
            env=env, cwd=REPO_ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        started = time.monotonic()
        first = wait_for(lambda: sorted(signals.glob("started-*")), 90, "the probe's first attempt",
                         process=materialize, log=log)
        assert len(first) == 1
        pid = int(first[0].name.split("-")[1])
        assert pid in workers.values(), (pid, workers)
        partial = Path(first[0].read_text())
        assert (partial / "first.txt").is_file() and not (partial / "second.txt").exists()
        assert not target.exists()  # mid-step, the output is absent, not partial
        os.kill(pid, signal.SIGKILL)
        (signals / RELEASE).write_text("go\n")
        rc = materialize.wait(timeout=120)
        elapsed = time.monotonic() - started
    finally:
        stop_process_group(materialize)
    print(f"killed worker {pid}; the run ended {elapsed:.1f} s after the step first started")
    assert rc == 0, log.read_text()[-4000:]

    attempts = sorted(signals.glob("started-*"))
    assert len(attempts) == 2, attempts
    (second,) = [p for p in attempts if p != first[0]]
    assert int(second.name.split("-")[1]) != pid
    assert {p.name: p.read_text() for p in target.iterdir()} == PARTS  # whole
    with dg.DagsterInstance.from_config(str(home)) as instance:
        (run,) = instance.get_runs()
        assert run.status == dg.DagsterRunStatus.SUCCESS
        records = _materialisations(instance, dg.AssetKey(FAULT_STAGE))
        assert [r.partition_key for r in records] == [FAULT_PARTITION]
        starts = _step_events(instance, run.run_id, dg.DagsterEventType.STEP_START)
        successes = _step_events(instance, run.run_id, dg.DagsterEventType.STEP_SUCCESS)
        assert len(starts) == 2 and len(successes) == 1
        assert starts[0].dagster_event.pid == pid and successes[0].dagster_event.pid != pid
        metadata = records[0].asset_materialization.metadata
        assert json.loads(json.dumps(metadata["pid"].value)) == successes[0].dagster_event.pid
