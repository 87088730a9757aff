"""A weekly schedule per category that regenerates every partition (off by default).

Useful after an upstream change the content hashes cannot see (a new simulator, retuned defaults):
the run key carries the tick's date, so each week's runs are requested once.
"""


import dagster as dg
from dagster._core.definitions.unresolved_asset_job_definition import UnresolvedAssetJobDefinition

from assets.partitions import mesh_partitions


def build_regenerate_schedule(category: str, job: UnresolvedAssetJobDefinition) -> dg.ScheduleDefinition:
    partitions = mesh_partitions(category)

    @dg.schedule(
        name=f"{category}_weekly_regenerate",
        job=job,
        cron_schedule="0 3 * * 0",
        default_status=dg.DefaultScheduleStatus.STOPPED,
        description=f"Re-materialises every {category} partition once a week.",
    )
    def regenerate(context: dg.ScheduleEvaluationContext) -> list[dg.RunRequest] | dg.SkipReason:
        keys = context.instance.get_dynamic_partitions(partitions.name)
        if not keys:
            return dg.SkipReason(f"no {category} partitions yet")
        stamp = context.scheduled_execution_time.strftime("%Y-%m-%d")
        return [dg.RunRequest(run_key=f"{key}:{stamp}", partition_key=key) for key in keys]

    return regenerate
