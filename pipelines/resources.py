"""Resources: where the mesh library and the large outputs live, chosen per deployment.

``AFFORDGEN_DEPLOYMENT`` picks the deployment (``local``, the default, or ``ci``); the folders come
from ``AFFORDGEN_MESH_LIBRARY`` and ``AFFORDGEN_STORAGE_ROOT`` when set, else from the project.
A cluster points these at shared storage and swaps the run launcher / executor in dagster.yaml,
not in code.
"""

from __future__ import annotations

import os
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


def deployment() -> str:
    return os.environ.get("AFFORDGEN_DEPLOYMENT", "local")


def default_resources() -> dict[str, dg.ConfigurableResource]:
    library = os.environ.get("AFFORDGEN_MESH_LIBRARY")
    storage = os.environ.get("AFFORDGEN_STORAGE_ROOT")
    return {
        "mesh_library": MeshLibrary(root=library) if library else MeshLibrary(),
        "storage": StorageRoot(root=storage) if storage else StorageRoot(),
    }


def default_executor() -> dg.ExecutorDefinition:
    """Multiprocess locally (one step per core); in-process in CI, where runs are small."""
    if deployment() == "ci":
        return dg.in_process_executor
    return dg.multiprocess_executor.configured({"max_concurrent": max(1, (os.cpu_count() or 2))})
