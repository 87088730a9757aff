"""The mesh-library sensor on a real Dagster instance: partitions, run keys, chunks, changes, and a fresh
storage root, where the sensor first materialises the tasks' sources and runs the meshes once they exist."""

from __future__ import annotations

import json
from pathlib import Path

import dagster as dg
import pytest
import trimesh

from pipelines.definitions import defs
from pipelines.resources import MeshLibrary


def _write_box(path: Path, size: float = 0.1) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(size, size * 0.8, size * 1.2)).export(path)


def _sources_recorded(instance: dg.DagsterInstance) -> dg.DagsterInstance:
    """The mug tasks' sources as materialised (the scanning tests are about the library, not the sources)."""
    for task in ("mug-hang", "mug-pour"):
        instance.report_runless_asset_event(dg.AssetMaterialization("source_demos", partition=task))
    return instance


def _tick(instance: dg.DagsterInstance, library: Path, cursor: str | None) -> dg.SensorResult:
    sensor = defs.resolve_sensor_def("mug_mesh_library_sensor")
    context = dg.build_sensor_context(
        instance=instance, cursor=cursor, resources={"mesh_library": MeshLibrary(root=str(library))}
    )
    result = sensor(context)
    assert isinstance(result, dg.SensorResult)
    for request in result.dynamic_partitions_requests or []:
        instance.add_dynamic_partitions(request.partitions_def_name, list(request.partition_keys))
    return result


@pytest.fixture
def library(tmp_path: Path) -> Path:
    for i in range(5):
        _write_box(tmp_path / "mug" / f"mug_{i:03d}.obj", 0.1 + i * 0.01)
    return tmp_path


def test_first_tick_adds_every_file_and_requests_each_once(library: Path) -> None:
    with dg.instance_for_test() as instance:
        _sources_recorded(instance)
        result = _tick(instance, library, None)
        keys = sorted(r.partition_key for r in result.run_requests)
        assert keys == [f"mug_{i:03d}" for i in range(5)]
        assert sorted(instance.get_dynamic_partitions("meshes_mug")) == keys
        assert len({r.run_key for r in result.run_requests}) == 5
        again = _tick(instance, library, result.cursor)
        assert not again.run_requests and again.skip_reason is not None


def test_new_and_changed_files_only(library: Path) -> None:
    with dg.instance_for_test() as instance:
        _sources_recorded(instance)
        first = _tick(instance, library, None)
        _write_box(library / "mug" / "my new mug.obj", 0.2)
        _write_box(library / "mug" / "mug_002.obj", 0.3)  # new bytes under an old name
        second = _tick(instance, library, first.cursor)
        requested = {r.partition_key: r.run_key for r in second.run_requests}
        assert set(requested) == {"mug_002", next(k for k in requested if k.startswith("my_new_mug-"))}
        old_run_key = next(r.run_key for r in first.run_requests if r.partition_key == "mug_002")
        assert requested["mug_002"] != old_run_key
        assert len(instance.get_dynamic_partitions("meshes_mug")) == 6


def test_touching_a_file_without_new_bytes_runs_nothing(library: Path) -> None:
    with dg.instance_for_test() as instance:
        _sources_recorded(instance)
        first = _tick(instance, library, None)
        path = library / "mug" / "mug_001.obj"
        path.write_bytes(path.read_bytes())  # new mtime, same content
        assert not _tick(instance, library, first.cursor).run_requests


def test_large_library_is_scanned_in_chunks(library: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AFFORDGEN_SENSOR_CHUNK", "2")
    with dg.instance_for_test() as instance:
        _sources_recorded(instance)
        cursor, seen = None, []
        for _ in range(3):
            result = _tick(instance, library, cursor)
            assert len(result.run_requests) <= 2
            seen += [r.partition_key for r in result.run_requests]
            cursor = result.cursor
        assert sorted(seen) == [f"mug_{i:03d}" for i in range(5)]
        assert len(json.loads(cursor)["fingerprints"]) == 5
        assert not _tick(instance, library, cursor).run_requests


def test_fresh_storage_root_materialises_the_sources_first_then_runs_the_meshes(make_project) -> None:
    """Switched on first, over an empty storage root: the first tick asks for the mug tasks' sources only
    (mesh runs read them), the meshes wait; once the sources exist the next tick runs every mug, and
    that run works."""
    from affordgen_ops.conventions import default_source_key
    from affordgen_ops.meshes.generators import generate
    from affordgen_ops.meshes.library import write_generated
    from pipelines.commands import failure_line, launch_job_run
    from pipelines.definitions import build_definitions

    project = make_project("mug", 2)
    library = project / "library"
    write_generated(generate("teapot", 0), library / "teapot" / f"{default_source_key('teapot')}.obj")  # mug-pour's
    defs = build_definitions()
    sensor = defs.resolve_sensor_def("mug_mesh_library_sensor")
    instance = dg.DagsterInstance.get()

    def tick(cursor: str | None) -> dg.SensorResult:
        context = dg.build_sensor_context(instance=instance, cursor=cursor, definitions=defs,
                                          resources={"mesh_library": MeshLibrary(root=str(library))})
        result = sensor(context)
        for request in result.dynamic_partitions_requests or []:
            instance.add_dynamic_partitions(request.partitions_def_name, list(request.partition_keys))
        return result

    first = tick(None)
    assert sorted((r.job_name, r.partition_key) for r in first.run_requests) == [
        ("source_demos_job", "mug-hang"), ("source_demos_job", "mug-pour")]
    assert first.cursor is None  # nothing scanned: the mugs wait for their sources
    for request in first.run_requests:
        result = launch_job_run(request.job_name, request.partition_key, instance)
        assert result.success, failure_line(result)

    second = tick(first.cursor)
    mesh_requests = sorted(second.run_requests, key=lambda r: r.partition_key)
    assert [(r.job_name, r.partition_key) for r in mesh_requests] == [
        ("mug_meshes_job", "mug_000"), ("mug_meshes_job", "mug_001")]
    run = launch_job_run("mug_meshes_job", "mug_001", instance, tags=mesh_requests[1].tags)
    assert run.success, failure_line(run)
    storage = project / "storage"
    for task in ("mug_hang", "mug_pour"):
        assert (storage / "keypoint_correspondences" / task / "mug_001" / "correspondence.json").exists()
    assert not tick(second.cursor).run_requests
