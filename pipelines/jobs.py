"""Jobs: one per mesh category, selecting every asset partitioned by that category's meshes."""

from __future__ import annotations

import dagster as dg
from dagster._core.definitions.unresolved_asset_job_definition import UnresolvedAssetJobDefinition

from pipelines.partitions import mesh_partitions


def category_job_name(category: str) -> str:
    return f"{category}_meshes_job"


def build_category_job(category: str, assets: list[dg.AssetsDefinition]) -> UnresolvedAssetJobDefinition:
    """The job a new mesh of ``category`` runs: canonicalisation and every per-task stage of that mesh."""
    partitions = mesh_partitions(category)
    keys = [key for a in assets if a.partitions_def == partitions for key in a.keys]
    return dg.define_asset_job(
        category_job_name(category),
        selection=dg.AssetSelection.assets(*keys),
        partitions_def=partitions,
        description=f"Everything one {category} mesh flows into, for one partition.",
    )
