"""The deployment: which folders the resources point at and which executor runs the steps.

``AFFORDGEN_DEPLOYMENT`` picks the deployment (``local``, the default, or ``ci``); the folders come
from ``AFFORDGEN_MESH_LIBRARY`` and ``AFFORDGEN_STORAGE_ROOT`` when set, else from the project.
A cluster points these at shared storage, ``dagster.yaml`` at Postgres, and ``AFFORDGEN_EXECUTOR=dask``
at its Dask scheduler (``pipelines.executors``, docs/deployment.md): no code changes.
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
    """The jobs' executor (``pipelines.executors``): its mode comes from the deployment, not from code.

    Multiprocess locally (one step per core); in process in CI, where runs are small;
    ``AFFORDGEN_EXECUTOR`` (``multiprocess``, ``in_process`` or ``dask``) overrides both.
    ``affordgen pipeline demo`` sets ``in_process`` unless it is set, since its many small runs would
    otherwise each start a Python process per step (seconds each) and load the feature model again in
    every one. ``dask`` sends each step to the scheduler at ``AFFORDGEN_DASK_SCHEDULER``
    (docs/deployment.md); a run's ``execution`` config overrides the default.
    """
    from pipelines.executors import affordgen_executor

    return affordgen_executor()
