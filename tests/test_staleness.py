"""Caches are never stale: every asset's code version is a hash of the code it runs (``affordgen_ops.versioning``),
so changing generation code makes ``<task>/trajectories`` stale on a real Dagster instance."""

from __future__ import annotations

import shutil
from pathlib import Path

import dagster as dg
import pytest
from dagster._core.definitions.data_version import CachingStaleStatusResolver, StaleCauseCategory, StaleStatus
from dagster._core.loader import LoadingContextForTest

from affordgen_ops import versioning
from affordgen_ops.trajectories.generate import GENERATION_MODULES
from affordgen_ops.versioning import code_version, source_files

REPO_ROOT = Path(__file__).resolve().parent.parent
TRAJECTORIES = ("assets.trajectories", *GENERATION_MODULES)
KEY = dg.AssetKey(["mug_hang", "trajectories"])


@pytest.fixture
def code_copy(tmp_path: Path) -> Path:
    """A copy of the project's code somewhere else (another machine's checkout, as far as paths go)."""
    for package in ("affordgen_ops", "assets", "pipelines"):
        shutil.copytree(REPO_ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_version_is_the_code_not_the_checkout(code_copy: Path) -> None:
    assert code_version(*TRAJECTORIES, root=code_copy) == code_version(*TRAJECTORIES)
    files = {p.relative_to(REPO_ROOT).as_posix() for p in source_files(TRAJECTORIES)}
    # what generation imports, found from its import statements: the planner, the simulator, the experts
    assert {"affordgen_ops/trajectories/replay.py", "affordgen_ops/sim/__init__.py",
            "affordgen_ops/conventions.py", "assets/trajectories.py"} <= files
    assert "assets/canonical_meshes.py" not in files


def test_changing_generation_code_changes_its_version_only(code_copy: Path) -> None:
    canonical = ("assets.canonical_meshes", "affordgen_ops.canonical_store")
    before = {"trajectories": code_version(*TRAJECTORIES, root=code_copy),
              "canonical": code_version(*canonical, root=code_copy)}
    replay = code_copy / "affordgen_ops" / "trajectories" / "replay.py"
    replay.write_text(replay.read_text() + "\n# a changed formula\n")
    versioning._cached_version.cache_clear()
    assert code_version(*TRAJECTORIES, root=code_copy) != before["trajectories"]
    assert code_version(*canonical, root=code_copy) == before["canonical"]


def test_changed_generation_code_makes_trajectories_stale(code_copy: Path, monkeypatch: pytest.MonkeyPatch,
                                                          tmp_path: Path) -> None:
    """A partition materialised by today's code; the generation code changes; the instance calls it stale
    because of its code version (what the UI shows as "code version changed")."""
    from pipelines.definitions import build_definitions

    defs = build_definitions()
    recorded = defs.resolve_asset_graph().get(KEY).code_version
    assert recorded == code_version(*TRAJECTORIES)
    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions("meshes_mug", ["mug_001"])
        # what a run of today's code records with the materialisation (the run's code-version tag)
        instance.report_runless_asset_event(dg.AssetMaterialization(
            KEY, partition="mug_001", tags={"dagster/code_version": recorded}))

        def code_causes(definitions: dg.Definitions) -> list:
            resolver = CachingStaleStatusResolver(instance, definitions.resolve_asset_graph(),
                                                  LoadingContextForTest(instance))
            causes = resolver.get_stale_causes(KEY, "mug_001")
            return [c for c in causes if c.asset_key == KEY and c.category == StaleCauseCategory.CODE], resolver

        causes, _ = code_causes(defs)
        assert causes == []

        replay = code_copy / "affordgen_ops" / "trajectories" / "replay.py"
        replay.write_text(replay.read_text() + "\n# a changed formula\n")
        monkeypatch.setattr(versioning, "PROJECT_ROOT", code_copy)
        changed = build_definitions()
        assert changed.resolve_asset_graph().get(KEY).code_version != recorded
        causes, resolver = code_causes(changed)
        assert causes and "code version" in causes[0].reason
        assert resolver.get_status(KEY, "mug_001") == StaleStatus.STALE
