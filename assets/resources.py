"""The resources assets read: where the mesh library and the large outputs live.

The folders come from the deployment (``pipelines.resources.default_resources`` reads
``AFFORDGEN_MESH_LIBRARY`` and ``AFFORDGEN_STORAGE_ROOT``); the defaults are the project's own
folders, so a notebook or a test can build them without a deployment.
"""

from __future__ import annotations

from pathlib import Path

import dagster as dg

from affordgen_ops.conventions import BUNDLED_MESH_LIBRARY, stage_dir
from affordgen_ops.meshes.catalog import MeshEntry, resolve_key

PROJECT_ROOT = Path(__file__).resolve().parent.parent


class MeshLibrary(dg.ConfigurableResource):
    """The folder of mesh files, one sub-folder per category."""

    root: str = str(PROJECT_ROOT / BUNDLED_MESH_LIBRARY)

    @property
    def path(self) -> Path:
        return Path(self.root)

    def resolve(self, category: str, partition_key: str) -> MeshEntry:
        return resolve_key(self.path, category, partition_key)


class StorageRoot(dg.ConfigurableResource):
    """Root folder of every large output (meshes, parquet, MCAP, checkpoints), laid out by stage."""

    root: str = str(PROJECT_ROOT / "storage")

    def stage_dir(self, stage: str, scope: str, partition_key: str | None = None) -> Path:
        return stage_dir(self.root, stage, scope, partition_key)
