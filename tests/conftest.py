"""Shared fixtures: real mesh files written to temporary folders, and the real-mesh folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
REAL_MESHES = REPO_ROOT.parent / "shared" / "real_meshes"

# Tests never touch the user's instance or storage.
os.environ.setdefault("AFFORDGEN_DEPLOYMENT", "ci")


@pytest.fixture(scope="session")
def real_meshes() -> Path:
    if not REAL_MESHES.is_dir():
        pytest.skip(f"real meshes not found at {REAL_MESHES}")
    return REAL_MESHES



@pytest.fixture
def make_project(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A factory for a temporary project: ``count`` generated meshes of ``category`` (seeds 0..count-1, so
    ``_000`` is the source), a storage root and a DAGSTER_HOME, and Definitions rebuilt to read them."""
    from affordgen_ops.meshes.generators import generate
    from affordgen_ops.meshes.library import write_generated
    from pipelines.definitions import build_definitions

    def make(category: str, count: int, deployment: str | None = None) -> Path:
        library = tmp_path / "library"
        for seed in range(count):
            write_generated(generate(category, seed), library / category / f"{category}_{seed:03d}.obj")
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
