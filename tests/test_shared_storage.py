"""A storage root that is an fsspec URL: publish a finished folder, fetch it back, never accept half of one.

fsspec's ``memory://`` filesystem stands for an object store (no rename: files, then the completion marker);
a ``file://`` URL is a local folder (one rename). Real files, a real Dagster instance and a real asset.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import dagster as dg
import pytest

from affordgen_ops.errors import AffordGenError
from affordgen_ops.storage import (
    COMPLETE_MARKER,
    fetch_directory,
    is_url,
    local_root,
    publish_directory,
    read_location_bytes,
    read_marker,
    write_location_bytes,
)
from assets.resources import StorageRoot

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def memory_root() -> Iterator[str]:
    """A fresh prefix of the process-wide memory filesystem (removed after the test)."""
    from upath import UPath

    root = f"memory://affordgen-test-{uuid.uuid4().hex[:12]}/storage"
    yield root
    path = UPath(root).parent
    if path.exists():
        path.fs.rm(path.path, recursive=True)


def _folder(path: Path, files: dict[str, bytes]) -> Path:
    for name, data in files.items():
        (path / name).parent.mkdir(parents=True, exist_ok=True)
        (path / name).write_bytes(data)
    return path


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != COMPLETE_MARKER}


def test_urls_and_plain_paths_are_told_apart(tmp_path: Path) -> None:
    assert not is_url("storage") and not is_url(str(tmp_path)) and not is_url(tmp_path)
    assert is_url("s3://bucket/x") and is_url("memory://x") and is_url(f"file://{tmp_path}")
    assert is_url("webdav+https://host/x") and not is_url("a/b://c")
    assert local_root(str(tmp_path)) == tmp_path
    assert local_root(f"file://{tmp_path}/a") == tmp_path / "a"
    assert local_root("memory://x/y") is None and local_root("gs://b/y") is None


def test_a_published_folder_comes_back_whole_and_is_fetched_once(tmp_path: Path, memory_root: str) -> None:
    files = {"trajectories.parquet": os.urandom(200_000), "outcomes.png": b"png", "retries/a.parquet": b"r"}
    url = f"{memory_root}/trajectories/mug_hang/mug_001"
    manifest = publish_directory(_folder(tmp_path / "out", files), url)
    assert set(manifest["files"]) == set(files)
    assert read_marker(url)["publish_id"] == manifest["publish_id"]

    cache = tmp_path / "cache"
    fetched = fetch_directory(url, cache)
    assert fetched.name == "mug_001" and _tree(fetched) == files
    assert fetch_directory(url, cache) == fetched  # the same publish: the cached copy, not a second download

    # published again with a file fewer: the stale file goes, a new cache folder replaces the old one
    del files["retries/a.parquet"]
    files["outcomes.png"] = b"png, second run"
    publish_directory(_folder(tmp_path / "out2", files), url)
    again = fetch_directory(url, cache)
    assert again != fetched and _tree(again) == files and not fetched.exists()
    from upath import UPath

    remote = {p.name for p in UPath(url).rglob("*") if p.is_file()}
    assert remote == {"trajectories.parquet", "outcomes.png", COMPLETE_MARKER}  # the stale retry file is gone


def test_an_interrupted_publish_leaves_nothing_a_reader_accepts(tmp_path: Path, memory_root: str) -> None:
    url = f"{memory_root}/episodes/knife_cut/knife_001"
    files = {f"episode_{i:04d}.mcap": os.urandom(10_000) for i in range(5)}
    uploaded: list[str] = []

    def stop_after_two(name: str) -> None:  # the process dies after two of five uploads
        uploaded.append(name)
        if len(uploaded) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        publish_directory(_folder(tmp_path / "out", files), url, progress=stop_after_two)
    from upath import UPath

    assert len(list(UPath(url).iterdir())) == 2  # two files are there ...
    assert read_marker(url) is None and fetch_directory(url, tmp_path / "cache") is None  # ... and not accepted
    storage = StorageRoot(root=memory_root, cache=str(tmp_path / "cache"))
    with pytest.raises(AffordGenError, match="not published"):
        storage.input_dir("episodes", "knife_cut", "knife_001")
    assert storage.input_dir("episodes", "knife_cut", "knife_001", required=False) is None

    # a complete publish, then a second one interrupted: the first is withdrawn before any file changes
    publish_directory(_folder(tmp_path / "first", files), url)
    uploaded.clear()
    with pytest.raises(KeyboardInterrupt):
        publish_directory(_folder(tmp_path / "second", {n: b"new" for n in files}), url, progress=stop_after_two)
    assert read_marker(url) is None and fetch_directory(url, tmp_path / "cache2") is None


def test_a_folder_changed_behind_the_marker_is_refused(tmp_path: Path, memory_root: str) -> None:
    url = f"{memory_root}/canonical_meshes/mug/mug_003"
    publish_directory(_folder(tmp_path / "out", {"mesh.obj": b"v 0 0 0\n", "canonical.json": b"{}"}), url)
    write_location_bytes(f"{url}/mesh.obj", b"v 1 1 1\n")  # a writer that bypasses the layer
    with pytest.raises(AffordGenError, match=r"mesh\.obj: does not match its completion marker"):
        fetch_directory(url, tmp_path / "cache")
    assert not any((tmp_path / "cache").rglob(COMPLETE_MARKER))  # nothing half-fetched is kept


def test_the_resource_publishes_on_success_only(tmp_path: Path, memory_root: str) -> None:
    storage = StorageRoot(root=memory_root, cache=str(tmp_path / "cache"))
    assert storage.shared
    with storage.output_dir("correspondences", "mug_hang", "mug_002") as tmp:
        (tmp / "correspondence.json").write_text('{"ok": 1}')
    location = storage.location("correspondences", "mug_hang", "mug_002")
    assert location == f"{memory_root}/correspondences/mug_hang/mug_002"
    # the finished folder became the cached copy of its publish: read back without a download
    fetched = storage.input_dir("correspondences", "mug_hang", "mug_002")
    assert json.loads((fetched / "correspondence.json").read_text()) == {"ok": 1}
    assert not any((tmp_path / "cache" / "staging").iterdir())

    with pytest.raises(RuntimeError), storage.output_dir("correspondences", "mug_hang", "mug_004") as tmp:
        (tmp / "correspondence.json").write_text("half")
        raise RuntimeError("the stage failed")
    assert storage.input_dir("correspondences", "mug_hang", "mug_004", required=False) is None
    with pytest.raises(AffordGenError, match="local storage root only"):
        storage.stage_dir("dataset", "mug_hang", "affordgen_3x3")

    # one file: a single upload on an object store, a rename locally
    write_location_bytes(f"{memory_root}/report/all/report.md", b"# report\n")
    assert read_location_bytes(f"{memory_root}/report/all/report.md") == b"# report\n"
    with pytest.raises(AffordGenError, match="no such file"):
        read_location_bytes(f"{memory_root}/report/all/missing.md")


def test_a_plain_path_and_file_url_keep_the_local_layout(tmp_path: Path) -> None:
    for root in (str(tmp_path / "plain"), f"file://{tmp_path / 'url'}"):
        storage = StorageRoot(root=root, cache=str(tmp_path / "cache"))
        assert not storage.shared
        folder = local_root(root) / "trajectories" / "mug_hang" / "mug_001"
        assert storage.stage_dir("trajectories", "mug_hang", "mug_001") == folder
        assert storage.input_dir("trajectories", "mug_hang", "mug_001") == folder  # as stage_dir, even absent
        assert storage.input_dir("trajectories", "mug_hang", "mug_001", required=False) is None
        with storage.output_dir("trajectories", "mug_hang", "mug_001") as tmp:
            assert tmp.parent == folder.parent  # beside the target: the rename is atomic
            (tmp / "trajectories.parquet").write_bytes(b"p")
        assert sorted(p.name for p in folder.iterdir()) == ["trajectories.parquet"]  # no marker locally
        with pytest.raises(RuntimeError), storage.output_dir("trajectories", "mug_hang", "mug_001") as tmp:
            (tmp / "trajectories.parquet").write_bytes(b"half")
            raise RuntimeError("the stage failed")
        assert (folder / "trajectories.parquet").read_bytes() == b"p"  # the previous output, whole
        assert [p.name for p in folder.parent.iterdir()] == ["mug_001"]  # and nothing else left behind
        with storage.output_target("episodes", "mug_hang", "mug_001") as target:
            assert target == local_root(root) / "episodes" / "mug_hang" / "mug_001"
        assert storage.location("episodes", "x", "y", "z.mcap") == str(local_root(root) / "episodes/x/y/z.mcap")
    assert not (tmp_path / "cache").exists()  # a local root never uses the cache


_KILLED_PUBLISH = """
import sys
from pathlib import Path
from affordgen_ops.storage import publish_directory
publish_directory(Path(sys.argv[1]), sys.argv[2])
"""


def test_a_killed_publish_to_a_file_url_leaves_the_previous_folder(tmp_path: Path) -> None:
    target = tmp_path / "root" / "episodes" / "knife_cut" / "knife_001"
    url = f"file://{target}"
    publish_directory(_folder(tmp_path / "first", {"episode_0000.mcap": b"old"}), url)
    big = _folder(tmp_path / "second", {f"episode_{i:04d}.mcap": bytes(4_000_000) for i in range(40)})
    child = subprocess.Popen([sys.executable, "-c", _KILLED_PUBLISH, str(big), url], cwd=REPO_ROOT)
    deadline = time.monotonic() + 60
    while not list(target.parent.glob(".knife_001.*.tmp")) and time.monotonic() < deadline:  # copying has begun
        time.sleep(0.01)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert list(target.parent.glob(".knife_001.*.tmp"))  # killed while copying: its leftover, beside the target
    assert _tree(target) == {"episode_0000.mcap": b"old"}  # the reader's folder: the previous one, whole
    assert fetch_directory(url, tmp_path / "cache") == target


def test_canonical_meshes_asset_publishes_to_a_url_root(tmp_path: Path, memory_root: str) -> None:
    from affordgen_ops.conventions import TASKS
    from assets.canonical_meshes import build_canonical_meshes_asset
    from assets.episodes import build_episodes
    from assets.partitions import mesh_partitions
    from assets.resources import MeshLibrary

    resources = {"mesh_library": MeshLibrary(root=str(REPO_ROOT / "data" / "meshes")),
                 "storage": StorageRoot(root=memory_root, cache=str(tmp_path / "cache"))}
    (tmp_path / "home").mkdir()
    with dg.instance_for_test(temp_dir=str(tmp_path / "home")) as instance:
        instance.add_dynamic_partitions(mesh_partitions("knife").name, ["knife_001"])
        result = dg.materialize([build_canonical_meshes_asset("knife")], partition_key="knife_001",
                                resources=resources, instance=instance)
        assert result.success
        metadata = result.asset_materializations_for_node(result.all_node_events[0].node_name)[0].metadata
        assert metadata["canonical_mesh"].value == f"{memory_root}/canonical_meshes/knife/knife_001/mesh.obj"
        manifest = read_marker(f"{memory_root}/canonical_meshes/knife/knife_001")
        assert {"mesh.obj", "canonical.json", "preview.png"} <= set(manifest["files"])

        # the next stage reads its inputs from the URL and says in one line what is not published yet
        failed = dg.materialize([build_episodes(TASKS["knife-cut"])], partition_key="knife_001",
                                resources=resources, instance=instance, raise_on_error=False,
                                selection=[dg.AssetKey(["knife_cut", "episodes"])])
        assert not failed.success
        message = next(e for e in failed.all_events if e.is_step_failure).step_failure_data.error.message
        assert f"{memory_root}/trajectories/knife_cut/knife_001/trajectories.parquet: no trajectories" in message


@pytest.mark.sim
@pytest.mark.slow
def test_the_chain_to_trajectories_runs_on_a_url_root(make_project, tmp_path: Path, memory_root: str,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """Source, canonical mesh, correspondence and trajectories of one knife, every file through memory://."""
    import shutil

    from affordgen_ops.trajectories.source import record_source_demo
    from affordgen_ops.trajectories.store import read_episodes
    from pipelines.commands import _failure_line, run_pipeline
    from pipelines.definitions import build_definitions

    make_project("knife", 2, deployment="ci")
    monkeypatch.setenv("AFFORDGEN_STORAGE_ROOT", memory_root)
    monkeypatch.setenv("AFFORDGEN_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr("pipelines.definitions.defs", build_definitions())
    source = run_pipeline([], tasks=["knife-cut"], progress=False)
    assert source.succeeded == ["source_demos/knife-cut"], source
    defs = build_definitions()
    instance = dg.DagsterInstance.get()
    instance.add_dynamic_partitions("meshes_knife", ["knife_000"])
    meshes = defs.resolve_job_def("knife_meshes_job").execute_in_process(
        partition_key="knife_000", instance=instance, raise_on_error=False)
    assert meshes.success, _failure_line(meshes)
    for folder in ("canonical_meshes/knife/knife_000", "keypoint_correspondences/knife_cut/knife_000"):
        assert read_marker(f"{memory_root}/{folder}") is not None, folder

    # one expert demonstration added to the published source, as a user would: fetch, record, publish
    storage = StorageRoot(root=memory_root, cache=str(tmp_path / "cache"))
    local = tmp_path / "knife-cut"
    shutil.copytree(storage.input_dir("source_demos", "knife-cut"), local)
    record_source_demo("knife-cut", local, seed=0, episodes=1)
    publish_directory(local, f"{memory_root}/source_demos/knife-cut")

    result = defs.resolve_job_def("knife_trajectories_job").execute_in_process(
        partition_key="knife_000", instance=instance, raise_on_error=False,
        run_config={"ops": {"knife_cut__trajectories": {"config": {"poses": 1, "seed": 0}}}})
    assert result.success, _failure_line(result)
    url = f"{memory_root}/trajectories/knife_cut/knife_000"
    assert {"trajectories.parquet", "outcomes.png"} <= set(read_marker(url)["files"])
    fetched = storage.input_dir("trajectories", "knife_cut", "knife_000")
    assert [e["episode"] for e in read_episodes(fetched / "trajectories.parquet")] == [0]
    record = instance.fetch_materializations(dg.AssetRecordsFilter(
        asset_key=dg.AssetKey(["knife_cut", "trajectories"]), asset_partitions=["knife_000"]), limit=1).records[0]
    assert record.asset_materialization.metadata["parquet"].value == f"{url}/trajectories.parquet"
    assert not (tmp_path / "storage").exists()  # nothing went to a local storage folder
