"""How a backfill of trajectories partitions speeds up from 1 to 2 Dask workers, and partitions per hour.

A backfill is one run per partition (``dagster job backfill``); each run sends its step to the Dask
cluster of ``scripts/dask_local.sh`` (PostgreSQL instance, ``dask scheduler``, N ``dask worker``
processes of one thread each), so the workers, not the runs, set how many partitions compute at once.
For each worker count: bring the deployment up, register the library's partitions, start its daemon (the
instance queues runs), backfill the category's trajectories job over ``--partitions``, wait until every
run has finished, bring it down.

The partitions' inputs (canonical meshes, correspondences, the task's source) must already be in
``--storage`` (e.g. after ``make demo``, which materialises them for the bundled knives). Wall time counts
from the backfill command to the last run's end: run launches and code-location imports included, as a
user sees them. Each backfill's steps are listed in the order they started, with their start and end: the
cluster starts queued steps longest first (their Dask priority is the step's last recorded duration,
``pipelines.executors.expected_step_seconds``), so the order shows whether a long step was left for last.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/backfill_speedup.py --storage storage \\
        --category knife --partitions knife_000 knife_001 knife_002 knife_004 --workers 1 2
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipelines.processes import stop_process_group  # noqa: E402

DEPLOY = REPO / "scripts" / "dask_local.sh"
BIN = REPO / ".venv" / "bin"


def deployment_env(storage: Path) -> dict[str, str]:
    """The environment of the deployment's processes (``dask_local.sh env``) with the benchmark's root."""
    env = dict(os.environ, AFFORDGEN_STORAGE_ROOT=str(storage.resolve()), AFFORDGEN_DEPLOYMENT="local")
    out = subprocess.run([str(DEPLOY), "env"], check=True, capture_output=True, text=True, cwd=REPO, env=env).stdout
    for line in out.splitlines():
        if line.startswith("export "):
            key, value = line[len("export "):].split("=", 1)
            env[key] = value.strip('"')
    return env


def backfill_once(workers: int, category: str, partitions: list[str], storage: Path, timeout_s: float) -> dict:
    import dagster as dg

    env = deployment_env(storage)
    subprocess.run([str(DEPLOY), "up", str(workers)], check=True, cwd=REPO, env=env)  # workers read the root
    os.environ.update({k: env[k] for k in ("DAGSTER_HOME", "DAGSTER_PG_URL")})  # the instance reads them
    try:
        with dg.DagsterInstance.from_config(env["DAGSTER_HOME"]) as instance:
            instance.add_dynamic_partitions(f"meshes_{category}", partitions)
            before = {b.backfill_id for b in instance.get_backfills()}
            # the deployment's instance queues runs (QueuedRunCoordinator): its daemon starts them
            daemon = subprocess.Popen([str(BIN / "dagster-daemon"), "run", "-m", "pipelines.definitions"], env=env,
                                      cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                                      start_new_session=True)
            started, launched = time.monotonic(), time.time()
            cli = subprocess.Popen(
                [str(BIN / "dagster"), "job", "backfill", "-m", "pipelines.definitions", "-j",
                 f"{category}_trajectories_job", "--partitions", ",".join(partitions), "--noprompt"],
                env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
            try:
                cli.wait(timeout=timeout_s)
                (backfill,) = [b for b in instance.get_backfills() if b.backfill_id not in before]
                while True:
                    runs = instance.get_runs(dg.RunsFilter(tags={"dagster/backfill": backfill.backfill_id}))
                    if len(runs) == len(partitions) and all(r.is_finished for r in runs):
                        wall = time.monotonic() - started
                        break
                    if time.monotonic() - started > timeout_s:
                        raise TimeoutError(f"{workers} worker(s): the backfill did not finish in {timeout_s:.0f} s")
                    time.sleep(1.0)
            finally:
                stop_process_group(cli)
                stop_process_group(daemon)
            ok = sum(r.status == dg.DagsterRunStatus.SUCCESS for r in runs)
            steps = step_timeline(instance, runs, launched)
    finally:
        subprocess.run([str(DEPLOY), "down"], check=False, cwd=REPO)
    print(f"  {workers} worker(s): {ok}/{len(partitions)} runs succeeded in {wall:.1f} s; steps in start order "
          "(partition/step: start-end s after the backfill command):", file=sys.stderr)
    for step in steps:
        print(f"    {step['partition']}/{step['step']}: {step['start_s']:.0f}-{step['end_s']:.0f}", file=sys.stderr)
    return {"workers": workers, "wall_s": wall, "succeeded": ok, "partitions": len(partitions), "steps": steps}


def step_timeline(instance, runs, launched: float) -> list[dict]:
    """Every step of ``runs`` with its start and end in seconds after ``launched`` (epoch), in start order:
    from the instance's own step records, so the order the cluster ran them in (longest first) shows."""
    steps = []
    for run in runs:
        for stats in instance.get_run_step_stats(run.run_id):
            if stats.start_time and stats.end_time:
                steps.append({"partition": run.tags.get("dagster/partition", "?"), "step": stats.step_key,
                              "start_s": stats.start_time - launched, "end_s": stats.end_time - launched})
    return sorted(steps, key=lambda s: s["start_s"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--storage", type=Path, required=True, help="a storage root holding the inputs")
    parser.add_argument("--category", default="knife")
    parser.add_argument("--partitions", nargs="+", required=True)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per backfill")
    args = parser.parse_args(argv)
    rows = [backfill_once(w, args.category, args.partitions, args.storage, args.timeout) for w in args.workers]
    base = rows[0]["wall_s"]
    first = rows[0]["workers"]
    print(f"| Dask workers | partitions | succeeded | wall (s) | partitions per hour | speedup vs {first} |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['workers']} | {r['partitions']} | {r['succeeded']} | {r['wall_s']:.1f} | "
              f"{3600 * r['partitions'] / r['wall_s']:.0f} | {base / r['wall_s']:.2f}x |")
    return 0 if all(r["succeeded"] == r["partitions"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
