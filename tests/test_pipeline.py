"""The canonical-mesh stage through Dagster on a real SQLite instance: caching, isolation, bad input, CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import numpy as np
import pytest
import trimesh

from affordgen_ops.conventions import mesh_partition_key
from affordgen_ops.meshes.generators import generate
from affordgen_ops.meshes.library import write_generated
from pipelines.commands import run_pipeline

REPO_ROOT = Path(__file__).resolve().parent.parent
MUG_KEY = ("mug", "canonical_meshes")


@pytest.fixture
def project(make_project) -> Path:
    """A library of three generated mugs, a storage root and a DAGSTER_HOME, all temporary."""
    return make_project("mug", 3)


CORRESPONDENCE_KEY = ("mug_hang", "keypoint_correspondences")


def _materialisations(instance: dg.DagsterInstance, partition: str, key: tuple[str, str] = MUG_KEY) -> int:
    records = instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=dg.AssetKey(list(key)), asset_partitions=[partition]), limit=100
    ).records
    return len(records)


def test_adding_one_mesh_materialises_exactly_that_partition(project: Path) -> None:
    first = run_pipeline(["mug"], tasks=["mug-hang"], progress=False)
    mugs = [f"mug/mug_{i:03d}" for i in range(3)]
    assert sorted(first.succeeded) == [*mugs, "source_demos/mug-hang"] and not first.failed
    out = project / "storage" / "canonical_meshes" / "mug" / "mug_001"
    assert {p.name for p in out.iterdir()} == {"mesh.obj", "canonical.json", "preview.png"}
    assert (project / "storage" / "keypoint_correspondences" / "mug_hang" / "mug_001" / "correspondence.json").exists()

    write_generated(generate("mug", 7), project / "library" / "mug" / "mug_007.obj")
    second = run_pipeline(["mug"], tasks=["mug-hang"], progress=False)
    assert second.succeeded == ["mug/mug_007"]
    assert sorted(second.skipped) == [*mugs, "source_demos/mug-hang"]
    instance = dg.DagsterInstance.get()
    for key in (MUG_KEY, CORRESPONDENCE_KEY):
        assert [_materialisations(instance, f"mug_{i:03d}", key) for i in (0, 1, 2, 7)] == [1, 1, 1, 1]


def test_bad_files_fail_their_own_partition_only(project: Path) -> None:
    mug_dir = project / "library" / "mug"
    (mug_dir / "empty mug.obj").write_bytes(b"")
    (mug_dir / "garbage.ply").write_bytes(b"ply\nformat nonsense\n" + os.urandom(64))
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    vertices = box.vertices.copy()
    vertices[3] = np.nan
    (mug_dir / "nan.obj").write_text(
        "\n".join([f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a+1} {b+1} {c+1}" for a, b, c in box.faces])
    )
    (mug_dir / "müg ☕..obj").write_bytes((mug_dir / "mug_000.obj").read_bytes())

    summary = run_pipeline(["mug"], tasks=[], progress=False)
    failed = dict(summary.failed)
    assert len(summary.succeeded) == 4, summary  # the three mugs and the oddly named copy
    assert set(failed) == {f"mug/{mesh_partition_key(n)}" for n in ("empty mug.obj", "garbage.ply", "nan.obj")}
    for line in failed.values():
        assert "\n" not in line and "Traceback" not in line
    assert "file is empty" in failed[f"mug/{mesh_partition_key('empty mug.obj')}"]
    assert "NaN or infinite" in failed["mug/" + mesh_partition_key("nan.obj")]
    storage = project / "storage" / "canonical_meshes" / "mug"
    written = {p.name for p in storage.iterdir()}
    assert written == {"mug_000", "mug_001", "mug_002", mesh_partition_key("müg ☕..obj")}


def test_checks_and_metadata_are_recorded(project: Path) -> None:
    run_pipeline(["mug"], tasks=[], progress=False)
    instance = dg.DagsterInstance.get()
    record = instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=dg.AssetKey(list(MUG_KEY)), asset_partitions=["mug_000"]), limit=1
    ).records[0]
    metadata = record.asset_materialization.metadata
    assert metadata["preview"].value.startswith("![mug/mug_000](data:image/png;base64,")
    assert len(metadata["raw_to_canonical"].value) == 4
    checks = instance.event_log_storage.get_latest_asset_check_execution_by_key(
        [dg.AssetCheckKey(dg.AssetKey(list(MUG_KEY)), name) for name in
         ("watertight_after_repair", "scale_in_range", "keypoints_present")]
    )
    assert len(checks) == 3
    record_path = Path(os.environ["AFFORDGEN_STORAGE_ROOT"]) / "canonical_meshes/mug/mug_000/canonical.json"
    record_file = json.loads(record_path.read_text())
    assert set(record_file["keypoints"]) == {"handle_grip", "handle_hole", "pour_lip"}


def test_dagster_cli_materialises_registered_partitions(project: Path) -> None:
    """What CI users run: `dagster asset materialize` on the real code location."""
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    bindir = Path(sys.executable).parent
    subprocess.run([str(bindir / "affordgen"), "pipeline", "sync", "--category", "mug"], check=True, env=env,
                   cwd=REPO_ROOT, capture_output=True)
    result = subprocess.run(
        [str(bindir / "dagster"), "asset", "materialize", "-m", "pipelines.definitions",
         "--select", "mug/canonical_meshes", "--partition", "mug_002"],
        env=env, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert (project / "storage" / "canonical_meshes" / "mug" / "mug_002" / "mesh.obj").exists()


def test_cli_runs_are_ordinary_runs_of_the_code_location(project: Path) -> None:
    """What the UI lists on a job's page and the Overview: runs of the code location's job, with its
    origin (location ``affordgen``) and the job's own snapshot, so they re-execute from the UI."""
    from pipelines.definitions import defs

    summary = run_pipeline(["mug"], tasks=[], progress=False)
    assert len(summary.succeeded) == 3 and not summary.failed
    instance = dg.DagsterInstance.get()
    runs = instance.get_runs(filters=dg.RunsFilter(job_name="mug_meshes_job"))
    assert len(runs) == 3
    labelled = instance.get_runs(filters=dg.RunsFilter(tags={".dagster/repository": "__repository__@affordgen"}))
    assert {r.run_id for r in labelled} >= {r.run_id for r in runs}
    job_snapshot_id = defs.resolve_job_def("mug_meshes_job").get_job_snapshot_id()
    for run in runs:
        assert run.remote_job_origin.location_name == "affordgen" and run.job_code_origin is not None
        assert run.tags["dagster/partition"] in {"mug_000", "mug_001", "mug_002"}
        # a subset of the job (no task asked for): its snapshot names the job's own as its parent, which is what
        # the UI compares with the job it has loaded (no "may be a different version")
        lineage = instance.get_job_snapshot(run.job_snapshot_id).lineage_snapshot
        assert lineage is not None and lineage.parent_snapshot_id == job_snapshot_id


def test_source_demos_with_zero_episodes_keeps_the_recorded_demonstrations(project: Path) -> None:
    """The default (episodes = 0) never deletes recorded data: re-materialising the source keeps its demos."""
    assert run_pipeline([], tasks=["mug-hang"], progress=False).succeeded == ["source_demos/mug-hang"]
    demos = Path(os.environ["AFFORDGEN_STORAGE_ROOT"]) / "source_demos" / "mug-hang" / "demos"
    demos.mkdir()
    recorded = demos / "episode_0007.mcap"  # as `affordgen demo record` leaves it in the asset's folder
    recorded.write_bytes(b"recorded bytes " + os.urandom(32))
    content = recorded.read_bytes()
    again = run_pipeline([], tasks=["mug-hang"], force=True, progress=False)
    assert again.succeeded == ["source_demos/mug-hang"], again
    assert recorded.read_bytes() == content
    record = dg.DagsterInstance.get().fetch_materializations(
        dg.AssetRecordsFilter(asset_key=dg.AssetKey("source_demos"), asset_partitions=["mug-hang"]), limit=1).records[0]
    assert record.asset_materialization.metadata["episodes"].value == 1
    assert record.asset_materialization.metadata["episodes_kept"].value is True


def test_asset_descriptions_survive_the_uis_markdown() -> None:
    """The UI renders descriptions as Markdown, where a bare ``<storage>`` or ``<mesh>`` is an HTML tag and
    vanishes; placeholders belong inside backticks."""
    import re

    from pipelines.definitions import defs

    outside_code = re.compile(r"`[^`]*`")
    for asset in defs.resolve_asset_graph().asset_nodes:
        text = outside_code.sub("", asset.description or "")
        assert not re.search(r"<[A-Za-z][\w-]*>", text), f"{asset.key.to_user_string()}: {asset.description}"
