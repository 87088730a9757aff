"""The code location: ``dagster dev``, ``dagster asset materialize -m pipelines.definitions`` and ``dg`` load it."""

from __future__ import annotations

import dagster as dg

from affordgen_ops.conventions import CATEGORIES, TASKS
from assets.canonical_meshes import build_canonical_meshes_asset
from assets.task_assets import build_task_assets, source_demos, task_partitions
from assets.trajectories import build_trajectories
from pipelines.jobs import build_category_job, build_trajectories_job
from pipelines.resources import default_executor, default_resources
from pipelines.schedules import build_regenerate_schedule
from pipelines.sensors import build_mesh_library_sensor

SOURCE_JOB = "source_demos_job"


def build_definitions() -> dg.Definitions:
    assets: list[dg.AssetsDefinition] = [build_canonical_meshes_asset(category) for category in CATEGORIES]
    assets.append(source_demos)
    for task in TASKS.values():
        assets.extend(build_task_assets(task))
        assets.append(build_trajectories(task))
    jobs = {category: build_category_job(category, assets) for category in CATEGORIES}
    generation_jobs = [job for job in (build_trajectories_job(c, assets) for c in CATEGORIES) if job is not None]
    source_job = dg.define_asset_job(
        SOURCE_JOB, selection=dg.AssetSelection.assets(source_demos), partitions_def=task_partitions,
        description="Record (or import) one task's source: its source mesh, annotated points and demonstrations.",
    )
    return dg.Definitions(
        assets=assets,
        jobs=[*jobs.values(), *generation_jobs, source_job],
        sensors=[build_mesh_library_sensor(category, job) for category, job in jobs.items()],
        schedules=[build_regenerate_schedule(category, job) for category, job in jobs.items()],
        resources=default_resources(),
        executor=default_executor(),
    )


defs = build_definitions()
