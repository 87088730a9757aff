"""Shared fixtures: real mesh files written to temporary folders, and the real-mesh folder."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
REAL_MESHES = REPO_ROOT / "data" / "real_meshes"  # provenance and licences: its README.md

# The PostgreSQL fixtures of the deployment tests (postgres_server, postgres_url).
pytest_plugins = ["deployment_servers"]

# Tests never touch the user's instance or storage, nor the user's collision cache (one per session,
# shared by the session's processes: a mesh's hulls are computed once per run of the suite).
os.environ.setdefault("AFFORDGEN_DEPLOYMENT", "ci")
if "AFFORDGEN_COLLISION_CACHE" not in os.environ:
    os.environ["AFFORDGEN_COLLISION_CACHE"] = tempfile.mkdtemp(prefix="affordgen-collision-")
    atexit.register(shutil.rmtree, os.environ["AFFORDGEN_COLLISION_CACHE"], ignore_errors=True)


@pytest.fixture(scope="session")
def recorded_source(tmp_path_factory):
    """A factory: task name -> its source folder in a temporary storage (``<storage>/source_demos/<task>``):
    the bundled designated source mesh and points, and one expert demonstration (seed 0), made once."""
    made: dict[str, Path] = {}

    def make(task: str) -> Path:
        if task not in made:
            pytest.importorskip("sapien")
            from affordgen_ops.conventions import TASKS
            from affordgen_ops.task_source import prepare_task_source, source_entry
            from affordgen_ops.trajectories.source import record_source_demo

            spec = TASKS[task]
            source_dir = tmp_path_factory.mktemp("storage") / "source_demos" / task
            prepare_task_source(spec, source_entry(spec, REPO_ROOT / "data" / "meshes"), source_dir)
            record_source_demo(task, source_dir, seed=0, episodes=1)
            made[task] = source_dir
        return made[task]

    return make


@pytest.fixture(scope="session")
def real_meshes() -> Path:
    if not REAL_MESHES.is_dir():
        pytest.skip(f"real meshes not found at {REAL_MESHES}")
    return REAL_MESHES



@pytest.fixture
def make_project(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A factory for a temporary project: ``count`` generated meshes of ``category`` (seed 0 under the
    category's designated source key, seeds 1.. under ``<category>_000`` on, skipping it), a storage root
    and a DAGSTER_HOME, and Definitions rebuilt to read them."""
    from affordgen_ops.conventions import default_source_key
    from affordgen_ops.meshes.generators import generate
    from affordgen_ops.meshes.library import write_generated
    from pipelines.definitions import build_definitions

    def make(category: str, count: int, deployment: str | None = None) -> Path:
        library = tmp_path / "library"
        source = default_source_key(category)
        keys = [source] + [k for k in (f"{category}_{i:03d}" for i in range(count)) if k != source][: count - 1]
        for seed, key in enumerate(keys):
            write_generated(generate(category, seed), library / category / f"{key}.obj")
        home = tmp_path / "dagster_home"
        home.mkdir()
        (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
        monkeypatch.setenv("DAGSTER_HOME", str(home))
        monkeypatch.setenv("AFFORDGEN_MESH_LIBRARY", str(library))
        monkeypatch.setenv("AFFORDGEN_STORAGE_ROOT", str(tmp_path / "storage"))
        if deployment is not None:
            monkeypatch.setenv("AFFORDGEN_DEPLOYMENT", deployment)
        monkeypatch.setattr("pipelines.definitions.defs", build_definitions())
        return tmp_path

    return make
