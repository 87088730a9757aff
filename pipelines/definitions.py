"""The code location: ``dagster dev``, ``dagster asset materialize -m pipelines.definitions`` and ``dg`` load it."""

from __future__ import annotations

import dagster as dg

from affordgen_ops.conventions import CATEGORIES, TASKS
from assets.baselines import build_baseline_assets
from assets.canonical_meshes import build_canonical_meshes_asset
from assets.dataset import build_dataset
from assets.episodes import build_episodes
from assets.evaluation import build_evaluation
from assets.policy import build_policy
from assets.report import build_overall_report, build_task_report
from assets.task_assets import build_task_assets, source_demos
from assets.trajectories import build_trajectories
from pipelines.jobs import SOURCE_JOB, build_category_job, build_source_job, build_trajectories_job
from pipelines.resources import default_executor, default_resources
from pipelines.schedules import build_regenerate_schedule
from pipelines.sensors import build_mesh_library_sensor

__all__ = ["SOURCE_JOB", "build_definitions", "defs"]


def build_definitions() -> dg.Definitions:
    assets: list[dg.AssetsDefinition] = [build_canonical_meshes_asset(category) for category in CATEGORIES]
    assets.append(source_demos)
    for task in TASKS.values():
        assets.extend(build_task_assets(task))
        assets.append(build_trajectories(task))
        assets.append(build_episodes(task))
        assets.append(build_dataset(task))
        assets.append(build_policy(task))
        assets.append(build_evaluation(task))  # closed-loop rollouts (docs/evaluation.md)
        assets.extend(build_baseline_assets(task))  # DemoGen-/CPGen-style data (docs/baselines.md)
        assets.append(build_task_report(task))  # the task's tables, chart and rollouts (docs/evaluation.md)
    assets.append(build_overall_report())  # Table 1 and Table 3 over every task
    jobs = {category: build_category_job(category, assets) for category in CATEGORIES}
    generation_jobs = [job for job in (build_trajectories_job(c, assets) for c in CATEGORIES) if job is not None]
    source_job = build_source_job(source_demos)
    return dg.Definitions(
        assets=assets,
        jobs=[*jobs.values(), *generation_jobs, source_job],
        sensors=[build_mesh_library_sensor(category, job, source_job) for category, job in jobs.items()],
        schedules=[build_regenerate_schedule(category, job) for category, job in jobs.items()],
        resources=default_resources(),
        executor=default_executor(),
    )


defs = build_definitions()
