"""The code location: ``dagster dev``, ``dagster asset materialize -m pipelines.definitions`` and ``dg`` load ``defs``."""

from __future__ import annotations

import dagster as dg

from affordgen_ops.conventions import CATEGORIES
from assets.canonical_meshes import build_canonical_meshes_asset
from pipelines.jobs import build_category_job
from pipelines.resources import default_executor, default_resources
from pipelines.schedules import build_regenerate_schedule
from pipelines.sensors import build_mesh_library_sensor


def build_definitions() -> dg.Definitions:
    assets: list[dg.AssetsDefinition] = [build_canonical_meshes_asset(category) for category in CATEGORIES]
    jobs = {category: build_category_job(category, assets) for category in CATEGORIES}
    return dg.Definitions(
        assets=assets,
        jobs=list(jobs.values()),
        sensors=[build_mesh_library_sensor(category, job) for category, job in jobs.items()],
        schedules=[build_regenerate_schedule(category, job) for category, job in jobs.items()],
        resources=default_resources(),
        executor=default_executor(),
    )


defs = build_definitions()
