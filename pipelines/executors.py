"""The executor every job runs its steps with, chosen by the deployment rather than by code.

One executor, ``affordgen_executor``, with three modes under ``execution: config:`` in run config:

- ``multiprocess`` -- one child process per step on the machine of the run (``AFFORDGEN_DEPLOYMENT=local``,
  the default of ``dagster asset materialize`` and ``make dev``);
- ``in_process`` -- every step in the run's own process (``AFFORDGEN_DEPLOYMENT=ci``, and
  ``AFFORDGEN_EXECUTOR=in_process``, which ``affordgen pipeline demo`` sets);
- ``dask`` -- each step a task of an existing Dask cluster (``dask scheduler`` and ``dask worker`` processes,
  on this machine or others); ``AFFORDGEN_EXECUTOR=dask`` with ``AFFORDGEN_DASK_SCHEDULER=tcp://host:8786``.

The environment picks the default mode when the code location loads; a run's own ``execution`` config
(the launchpad, ``dagster job launch -c``) overrides it. The schema is the same in every process, so a Dask
worker whose environment picks another default still accepts the run config of a Dask run.

Why not ``dagster_dask.dask_executor`` as it is: it names each Dask task ``<job>.<step>``, and Dask treats
a key as the identity of a result, so two runs of one job at the same time (a backfill) on one cluster
would share one task; and it passes the run's record as a task argument, which Dask walks into and which
fails for a run that carries a partition subset (every backfill run). Here the key holds the run id behind
one shared prefix (``STEP_KEY_PREFIX``: Dask groups tasks by the part of the key before its first dash, so
every step of every run is one group whose durations the scheduler learns, and it balances them across
workers; a key starting with the run id made each run a group of its own, whose tasks went to workers
eagerly and stayed there while another worker idled: 1.39x from 1 to 2 workers), the step travels in
Dagster's own serialisation (as the multiprocess executor sends it), a failed
upstream step skips its downstream steps instead of running them without inputs, a task that Dask gives
up on (``KilledWorker``) fails its step with one line, and ``retries`` lets a step's ``RetryPolicy`` run
again on the worker. A worker that dies in a step is Dask's to handle: the scheduler runs the task again
on another worker (``distributed.scheduler.allowed-failures`` times, 3 by default); docs/deployment.md.

Longest first. Each task's Dask priority is how long its step took the last time it materialised its
asset's partition, else any partition (``expected_step_seconds``, from the instance's own step records), so that a
backfill's queued steps start longest first and no long step is left to run alone at the end while the
other workers idle (a mug backfill on 2 workers: mug-pour's 90-second steps first, then mug-hang's). The
scheduler keeps the queue only while each worker holds one task (``worker-saturation`` 1.0, which
``scripts/dask_local.sh`` and ``deploy/k8s/dask.yaml`` set); at Dask's default, 1.1, a one-thread worker
takes a second task into its own queue, in arrival order.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import dagster as dg
from dagster import _check as check
from dagster._core.definitions.executor_definition import (
    IN_PROC_CONFIG,
    MULTI_PROC_CONFIG,
    ExecutorRequirement,
    _core_in_process_executor_creation,
    _core_multiprocess_executor_creation,
    multiple_process_executor_requirements,
)
from dagster._core.errors import raise_execution_interrupts
from dagster._core.events import DagsterEvent, EngineEventData
from dagster._core.execution.api import create_execution_plan, execute_plan
from dagster._core.execution.context.system import PlanOrchestrationContext
from dagster._core.execution.plan.objects import StepFailureData
from dagster._core.execution.plan.plan import ExecutionPlan
from dagster._core.execution.retries import RetryMode, get_retries_config
from dagster._grpc.types import ExecuteStepArgs
from dagster._serdes import deserialize_value, serialize_value
from dagster._utils import iterate_with_context
from dagster._utils.error import serializable_error_info_from_exc_info
from dagster._utils.hosted_user_process import recon_job_from_origin

__all__ = [
    "DASK_RESOURCES_TAG",
    "DEFAULT_DASK_SCHEDULER",
    "EXECUTOR_MODES",
    "DaskStepExecutor",
    "affordgen_executor",
    "default_execution_config",
    "expected_step_seconds",
]

#: The modes of ``affordgen_executor`` (the keys under ``execution: config:``).
EXECUTOR_MODES = ("multiprocess", "in_process", "dask")
#: The start of every step's Dask key (``<prefix>-<run id>.<step key>``): one task group for all of them.
STEP_KEY_PREFIX = "affordgen_step"
#: Where ``dask scheduler`` listens by default.
DEFAULT_DASK_SCHEDULER = "tcp://127.0.0.1:8786"
#: An op tag (JSON) naming the Dask worker resources a step needs, e.g. ``{"GPU": 1}`` for workers started
#: with ``dask worker ... --resources GPU=1`` (the same tag ``dagster_dask`` reads).
DASK_RESOURCES_TAG = "dagster-dask/resource_requirements"

DASK_CONFIG = dg.Field(
    {
        "address": dg.Field(
            dg.StringSource, default_value=DEFAULT_DASK_SCHEDULER,
            description="The Dask scheduler, tcp://HOST:PORT (a string, or {env: VARIABLE}).",
        ),
        "retries": get_retries_config(),
    },
    description="Run each step as a task of an existing Dask cluster (dask scheduler + dask worker).",
)


def default_execution_config(environ: Mapping[str, str] | None = None) -> dict[str, dict[str, Any]]:
    """The mode (and its config) the deployment's environment picks, as ``execution: config:`` would say it.

    ``AFFORDGEN_EXECUTOR`` (``multiprocess``, ``in_process`` or ``dask``) wins; otherwise
    ``AFFORDGEN_DEPLOYMENT=ci`` means in process and anything else multiprocess, one step per core.
    """
    environ = os.environ if environ is None else environ
    mode = environ.get("AFFORDGEN_EXECUTOR") or ("in_process" if environ.get("AFFORDGEN_DEPLOYMENT") == "ci"
                                                 else "multiprocess")
    if mode not in EXECUTOR_MODES:
        raise dg.DagsterInvalidConfigError(
            f"AFFORDGEN_EXECUTOR={mode!r} is not one of {', '.join(EXECUTOR_MODES)}", [], mode)
    if mode == "dask":
        return {"dask": {"address": environ.get("AFFORDGEN_DASK_SCHEDULER") or DEFAULT_DASK_SCHEDULER}}
    if mode == "multiprocess":
        return {"multiprocess": {"max_concurrent": max(1, os.cpu_count() or 2)}}
    return {"in_process": {}}


def _requirements(config: Mapping[str, object]) -> Sequence[ExecutorRequirement]:
    return [] if "in_process" in config else multiple_process_executor_requirements()


def affordgen_executor(environ: Mapping[str, str] | None = None) -> dg.ExecutorDefinition:
    """The jobs' executor: every mode selectable by run config, the default from the environment."""

    @dg.executor(
        name="affordgen_executor",
        config_schema=dg.Field(
            dg.Selector({"multiprocess": MULTI_PROC_CONFIG, "in_process": IN_PROC_CONFIG, "dask": DASK_CONFIG}),
            default_value=default_execution_config(environ),
        ),
        requirements=_requirements,
    )
    def _executor(init_context: dg.InitExecutorContext) -> dg.Executor:
        ((mode, config),) = init_context.executor_config.items()
        if mode == "multiprocess":
            return _core_multiprocess_executor_creation(config)
        if mode == "in_process":
            return _core_in_process_executor_creation(config)
        return DaskStepExecutor(str(config["address"]), RetryMode.from_config(config["retries"]))

    return _executor


def _failed(events: Sequence[DagsterEvent]) -> bool:
    return any(e.is_step_failure for e in events)


def run_step_on_worker(upstream: Sequence[Sequence[str]], serialized_args: str) -> list[str]:
    """One step, in a Dask worker: a plan of that step alone, executed against the run's instance.

    ``serialized_args`` is the multiprocess executor's ``ExecuteStepArgs`` in Dagster's own serialisation
    (Dask would otherwise walk into Dagster's records, and pickling them ties both sides to one build);
    the events come back serialised the same way. ``upstream`` holds the events of the steps this one
    reads (passing their futures is what orders the tasks); if one of them failed, or the run is
    finished or being cancelled, this step does not run, as the multiprocess executor skips it.
    """
    args = deserialize_value(serialized_args, ExecuteStepArgs)
    if any(deserialize_value(e, DagsterEvent).is_step_failure for events in upstream for e in events):
        return []
    with dg.DagsterInstance.from_ref(check.not_none(args.instance_ref)) as instance:
        run = check.not_none(instance.get_run_by_id(args.run_id), f"run {args.run_id} is not in the instance")
        if run.is_finished or run.status == dg.DagsterRunStatus.CANCELING:
            return []
        recon_job = recon_job_from_origin(check.not_none(run.job_code_origin)).get_subset(
            op_selection=run.resolved_op_selection, asset_selection=run.asset_selection,
            asset_check_selection=run.asset_check_selection)
        plan = create_execution_plan(recon_job, run_config=run.run_config,
                                     step_keys_to_execute=args.step_keys_to_execute, known_state=args.known_state)
        events = execute_plan(plan, recon_job, instance, run, run_config=run.run_config, retry_mode=args.retry_mode)
        return [serialize_value(e) for e in events]


def expected_step_seconds(instance: dg.DagsterInstance, step_key: str, asset_keys: Sequence[dg.AssetKey],
                          partition_key: str | None = None) -> int:
    """Whole seconds the step ``step_key`` took in the run that last materialised one of ``asset_keys``:
    for ``partition_key`` if that partition has been materialised (the same mesh costs about the same
    again), else for any partition; 0 when none has been, or that run kept no timing of the step."""
    for partitions in ([partition_key], None) if partition_key else (None,):
        for asset_key in asset_keys:
            found = instance.fetch_materializations(dg.AssetRecordsFilter(asset_key, asset_partitions=partitions),
                                                    limit=1).records
            if not found:
                continue
            for stats in instance.get_run_step_stats(found[0].run_id, step_keys=[step_key]):
                if stats.start_time and stats.end_time and stats.end_time > stats.start_time:
                    return round(stats.end_time - stats.start_time)
    return 0


def _step_asset_keys(step) -> list[dg.AssetKey]:
    return [output.properties.asset_key for output in step.step_outputs
            if output.properties is not None and output.properties.asset_key is not None]


def _dask_resources(tags: Mapping[str, str]) -> dict[str, float]:
    import json

    raw = tags.get(DASK_RESOURCES_TAG)
    return json.loads(raw) if raw else {}


class DaskStepExecutor(dg.Executor):
    """Each step of a run becomes one task of an existing Dask cluster, keyed by the run and the step."""

    def __init__(self, address: str, retries: RetryMode) -> None:
        self.address = address
        self._retries = retries

    @property
    def retries(self) -> RetryMode:
        return self._retries

    def execute(self, plan_context: PlanOrchestrationContext, execution_plan: ExecutionPlan) -> Iterator[DagsterEvent]:
        import dask.distributed

        if not plan_context.instance.is_persistent:
            raise dg.DagsterInvariantViolationError("the dask mode needs a persistent Dagster instance (DAGSTER_HOME)")
        run = plan_context.dagster_run
        recon_job = plan_context.reconstructable_job
        instance_ref = plan_context.instance.get_ref()
        yield DagsterEvent.engine_event(
            plan_context, f"Submitting the steps to the Dask scheduler at {self.address}",
            EngineEventData.in_process(os.getpid()),
        )
        with dask.distributed.Client(self.address) as client:
            futures: dict[str, Any] = {}
            steps = {}
            for level in execution_plan.get_steps_to_execute_by_level():
                for step in level:
                    upstream = [futures[key] for step_input in step.step_inputs
                                for key in step_input.dependency_keys if key in futures]
                    args = ExecuteStepArgs(
                        job_origin=recon_job.get_python_origin(), run_id=run.run_id, step_keys_to_execute=[step.key],
                        instance_ref=instance_ref, retry_mode=self._retries, known_state=execution_plan.known_state,
                    )
                    futures[step.key] = client.submit(
                        run_step_on_worker, upstream, serialize_value(args),
                        key=f"{STEP_KEY_PREFIX}-{run.run_id}.{step.key}",  # see the module docstring
                        resources=_dask_resources(step.tags),
                        priority=expected_step_seconds(plan_context.instance, step.key, _step_asset_keys(step),
                                                       run.tags.get("dagster/partition")),
                        pure=False,
                    )
                    steps[futures[step.key].key] = step
            completed = dask.distributed.as_completed(list(futures.values()), with_results=True, raise_errors=False)
            try:
                for future, result in iterate_with_context(raise_execution_interrupts, completed):
                    if isinstance(result, BaseException):
                        step_context = plan_context.for_step(steps[future.key])
                        yield DagsterEvent.step_failure_event(
                            step_context,
                            StepFailureData(
                                error=serializable_error_info_from_exc_info(
                                    (type(result), result, result.__traceback__)),
                                user_failure_data=None,
                            ),
                            message=f'Step "{step_context.step.key}" failed on the Dask cluster: '
                            f"{type(result).__name__}: {result}",
                        )
                        continue
                    for event in result:
                        yield deserialize_value(event, DagsterEvent)
            finally:
                client.cancel(list(futures.values()))

