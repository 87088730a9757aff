"""The deployment: which folders the resources point at and which executor runs the steps.

``AFFORDGEN_DEPLOYMENT`` picks the deployment (``local``, the default, or ``ci``); the folders come
from ``AFFORDGEN_MESH_LIBRARY`` and ``AFFORDGEN_STORAGE_ROOT`` when set, else from the project.
A cluster points these at shared storage and swaps the run launcher / executor in dagster.yaml,
not in code.
"""

from __future__ import annotations

import os

import dagster as dg

from assets.resources import PROJECT_ROOT, MeshLibrary, StorageRoot

__all__ = ["PROJECT_ROOT", "MeshLibrary", "StorageRoot", "default_executor", "default_resources", "deployment"]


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
    """Multiprocess locally (one step per core); in-process in CI, where runs are small.

    ``AFFORDGEN_EXECUTOR=in_process`` runs the steps in the launching process whatever the deployment:
    ``affordgen pipeline demo`` sets it, since its many small runs would otherwise each start a Python
    process per step (seconds each) and load the feature model again in every one.
    """
    if deployment() == "ci" or os.environ.get("AFFORDGEN_EXECUTOR") == "in_process":
        return dg.in_process_executor
    return dg.multiprocess_executor.configured({"max_concurrent": max(1, (os.cpu_count() or 2))})
