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
