"""Jobs: per mesh category, one for the fast per-mesh stages and one for demonstration generation.

``<category>_meshes_job`` (what the library sensor launches for a new or changed mesh) selects the
category's canonical meshes and every task's keypoint correspondences on them (``MESH_STAGES``);
``<category>_trajectories_job`` selects every ``<task>/trajectories``. Generation is minutes of
simulation per mesh and needs a source demonstration recorded with the expert (``source_demos`` with
``episodes >= 1``), so a new mesh must not start it unasked, and a library scan must keep taking seconds.
"""

from __future__ import annotations

import dagster as dg
from dagster._core.definitions.unresolved_asset_job_definition import UnresolvedAssetJobDefinition

from assets.partitions import mesh_partitions

#: The last part of a generation asset's key (``assets.trajectories.TRAJECTORIES_STAGE``).
GENERATION_STAGE = "trajectories"
#: The per-mesh stages before generation: what a new mesh runs unasked (seconds per mesh). The stages
#: after generation that share the mesh partitions (``<task>/episodes``) need its trajectories, so they
#: are in neither job: ``affordgen pipeline demo`` and the UI run them.
MESH_STAGES = ("canonical_meshes", "keypoint_correspondences")
#: The job that materialises one task's partition of ``source_demos``.
SOURCE_JOB = "source_demos_job"


def category_job_name(category: str) -> str:
    return f"{category}_meshes_job"


def trajectories_job_name(category: str) -> str:
    return f"{category}_trajectories_job"


def _category_keys(category: str, assets: list[dg.AssetsDefinition]) -> list[dg.AssetKey]:
    partitions = mesh_partitions(category)
    return [key for a in assets if a.partitions_def == partitions for key in a.keys]


def build_category_job(category: str, assets: list[dg.AssetsDefinition]) -> UnresolvedAssetJobDefinition:
    """The job a new mesh of ``category`` runs: canonicalisation and every per-task stage of that mesh
    short of generating demonstrations."""
    keys = [k for k in _category_keys(category, assets) if k.path[-1] in MESH_STAGES]
    return dg.define_asset_job(
        category_job_name(category),
        selection=dg.AssetSelection.assets(*keys),
        partitions_def=mesh_partitions(category),
        description=f"Everything one {category} mesh flows into, for one partition, except generation.",
    )


def build_trajectories_job(category: str, assets: list[dg.AssetsDefinition]) -> UnresolvedAssetJobDefinition | None:
    """Every task's simulation-checked demonstrations on one ``category`` mesh (None: no task uses it)."""
    keys = [k for k in _category_keys(category, assets) if k.path[-1] == GENERATION_STAGE]
    if not keys:
        return None
    return dg.define_asset_job(
        trajectories_job_name(category),
        selection=dg.AssetSelection.assets(*keys),
        partitions_def=mesh_partitions(category),
        description=f"Generate and simulation-check every task's demonstrations on one {category} mesh.",
    )


def build_source_job(source_asset: dg.AssetsDefinition) -> UnresolvedAssetJobDefinition:
    """One task's source (partitioned by task): what every mesh partition of that task reads first."""
    return dg.define_asset_job(
        SOURCE_JOB, selection=dg.AssetSelection.assets(source_asset), partitions_def=source_asset.partitions_def,
        description="Record (or import) one task's source: its source mesh, annotated points and demonstrations.",
    )
