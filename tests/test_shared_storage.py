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
    """Source, canonical mesh, correspondence, trajectories and DemoGen-style trajectories of one knife, every
    file through memory://."""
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

    # the DemoGen-style baseline on the same root: its copy's mesh published before the parquet naming it
    # (its episodes, rendered from the fetched mesh, take 30 s more: run by hand, not here)
    baseline = defs.get_assets_def(dg.AssetKey(["knife_cut", "baseline_trajectories"]))
    demogen = dg.materialize([baseline], partition_key="demogen", instance=instance, raise_on_error=False,
                             resources={**defs.resources, "storage": StorageRoot(root=memory_root,
                                                                                 cache=str(tmp_path / "baselines"))},
                             run_config={"ops": {"knife_cut__baseline_trajectories": {"config": {"demos": 1}}}})
    assert demogen.success, _failure_line(demogen)
    assert {"baseline.json", "knife_004/trajectories.parquet"} <= set(
        read_marker(f"{memory_root}/baseline_trajectories/knife_cut/demogen")["files"])
    assert "knife_004/mesh.obj" in read_marker(f"{memory_root}/baseline_meshes/knife_cut/demogen/seed_0")["files"]
    assert not (tmp_path / "storage").exists()  # nothing went to a local storage folder


def _episodes_folder(folder: Path, task: str, mesh: str, episodes: int, seed: int) -> Path:
    """An episodes folder as ``render_episodes`` leaves it (real MCAPs in the episodes' schema, 1024 points a
    step, and ``episodes.json``), its clouds and actions the synthetic reaching ones: no rendering needed."""
    import numpy as np

    from affordgen_ops.demos.data import Demo
    from affordgen_ops.episodes.folder import RECORD_NAME
    from affordgen_ops.episodes.record import RECORD_SCHEMA, write_episode
    from affordgen_ops.policy.synthetic import make_episodes
    from affordgen_ops.storage import sha256_file

    cloud, state, action, ends = make_episodes(episodes, seed, steps=10, num_points=1024)
    folder.mkdir(parents=True)
    records, start = [], 0
    for e, end in enumerate(ends):
        steps, pose = int(end - start), np.array([0, 0, 0, 1, 0, 0, 0], dtype=float)
        demo = Demo(task=task, control_freq=20.0, joint_names=[f"joint_{i}" for i in range(9)],
                    qpos=state[start:end].astype(float), qvel=np.zeros((steps, 9)), ee_pose=np.tile(pose, (steps, 1)),
                    gripper_width=np.zeros(steps), gripper_command=action[start:end, -1].astype(float),
                    action=action[start:end].astype(float), object_pose=np.tile(pose, (steps, 1, 1)),
                    goal_pose=np.tile(pose, (steps, 1)), points=cloud[start:end],
                    point_rgb=np.zeros((steps, 1024, 3), np.uint8), point_segment=np.zeros((steps, 1024), np.uint8),
                    success=True)
        path = write_episode(folder / f"episode_{e:04d}.mcap", demo)
        records.append({"file": path.name, "episode": e, "success": True, "sha256": sha256_file(path)})
        start = int(end)
    (folder / RECORD_NAME).write_text(json.dumps({"schema": RECORD_SCHEMA, "task": task, "mesh": mesh,
                                                  "episodes": records}))
    return folder


def _only(result: dg.ExecuteInProcessResult) -> dict:
    """The metadata of the run's one materialisation, as plain values."""
    event = result.get_asset_materialization_events()[0]
    return {k: v.value for k, v in event.materialization.metadata.items()}


@pytest.mark.sim
def test_dataset_policy_evaluation_and_reports_run_on_a_url_root(tmp_path: Path, memory_root: str) -> None:
    """Published episodes -> dataset -> policy -> evaluation -> reports, each step on its own "machine" (its own
    cache, so every input is fetched from memory://, never found locally), every output published there."""
    from affordgen_ops.conventions import TASKS, mesh_split
    from assets.dataset import build_dataset
    from assets.evaluation import build_evaluation
    from assets.policy import build_policy
    from assets.report import build_overall_report, build_task_report
    from assets.resources import MeshLibrary

    task, recipe = TASKS["knife-cut"], "affordgen_3x3"
    seen = [k for k in (f"knife_{i:03d}" for i in range(40)) if mesh_split(k) == "seen"][:4]
    for i, mesh in enumerate(seen[:3]):
        publish_directory(_episodes_folder(tmp_path / "render" / mesh, task.name, mesh, 3, i),
                          f"{memory_root}/episodes/knife_cut/{mesh}")
    write_location_bytes(f"{memory_root}/episodes/knife_cut/{seen[3]}/episodes.json", b"{}")  # no marker: not there
    library = MeshLibrary(root=str(REPO_ROOT / "data" / "meshes"))

    def run(asset: dg.AssetsDefinition, machine: str, config: dict | None = None, partition: str | None = recipe):
        resources = {"storage": StorageRoot(root=memory_root, cache=str(tmp_path / machine)), "mesh_library": library}
        op = asset.node_def.name
        return dg.materialize([asset], partition_key=partition, instance=instance, resources=resources,
                              run_config={"ops": {op: {"config": config}}} if config else None)

    (tmp_path / "home").mkdir()
    with dg.instance_for_test(temp_dir=str(tmp_path / "home")) as instance:
        dataset = _only(run(build_dataset(task), "dataset_machine"))
        assert dataset["path"] == f"{memory_root}/dataset/knife_cut/{recipe}/dataset.zarr"
        assert dataset["episodes"] == 9 and dataset["meshes"] == sorted(seen[:3])
        assert "dataset.zarr/.zattrs" in read_marker(f"{memory_root}/dataset/knife_cut/{recipe}")["files"]

        policy = _only(run(build_policy(task), "policy_machine",
                           {"steps": 4, "batch_size": 8, "device": "cpu", "checkpoint_every": 2}))
        assert policy["path"] == f"{memory_root}/policy/knife_cut/{recipe}" and policy["steps"] == 4
        assert {"policy.safetensors", "config.json", "training.json", "loss_curve.png"} <= set(
            read_marker(policy["path"])["files"])
        from upath import UPath

        checkpoints = UPath(f"{memory_root}/policy_checkpoints")  # removed once the policy is published
        assert checkpoints.exists() and not [p for p in checkpoints.rglob("*") if p.is_file()]

        evaluation = _only(run(build_evaluation(task), "evaluation_machine",
                               {"poses": 1, "seen_meshes": 0, "unseen_meshes": 0, "max_steps": 16}))
        url = f"{memory_root}/evaluation/knife_cut/{recipe}"
        assert evaluation["path"] == url and evaluation["source_rollouts"] == 1
        assert evaluation["source_mcaps"] == [f"{url}/source/{task.source_mesh_key}/rollouts/000.mcap"]
        assert {"source/summary.json", f"source/{task.source_mesh_key}/rollouts/000.mcap"} <= set(
            read_marker(url)["files"])

        report = _only(run(build_task_report(task), "report_machine", partition=None))
        assert report["path"] == f"{memory_root}/report/knife_cut" and report["evaluated_groups"] == 1
        assert report["rollouts"] == [f"{memory_root}/report/knife_cut/rollouts/{recipe}__source__"
                                      f"{task.source_mesh_key}__failure__000.mcap"]  # 16 steps: too short to cut
        fetched = StorageRoot(root=memory_root, cache=str(tmp_path / "reader")).input_dir("report", "knife_cut")
        data = json.loads((fetched / "report.json").read_text())
        assert [(c["recipe"], c["group"], c["successes"], c["rollouts"]) for c in data["cells"]
                if c["status"] == "measured"] == [(recipe, "source", 0, 1)]
        assert data["rollouts"] == report["rollouts"] and (fetched / "rollouts").is_dir()
        overall = _only(run(build_overall_report(), "report_machine", partition=None))
        assert overall["evaluated_groups"] == 1 and "knife-cut source" in overall["table"]
        assert "Table 3" in read_location_bytes(f"{memory_root}/report/all/report.md").decode()


def test_a_policy_resumed_on_another_machine_starts_from_the_published_checkpoint(tmp_path: Path,
                                                                                  memory_root: str) -> None:
    """Training stopped after its checkpoint at step 4 went up; the asset, run with another cache (another
    machine), fetches it and finishes with the weights of an uninterrupted run, bit for bit."""
    from affordgen_ops.conventions import TASKS
    from affordgen_ops.policy.dataset import load_store
    from affordgen_ops.policy.synthetic import write_synthetic_store
    from affordgen_ops.policy.train import prepare_config, train_policy
    from affordgen_ops.storage import published_children
    from assets.policy import CheckpointMirror, PolicyTrainingConfig, build_policy

    recipe, settings = "affordgen_4x5", {"steps": 6, "batch_size": 8, "device": "cpu", "checkpoint_every": 2}
    (tmp_path / "home").mkdir()
    with dg.instance_for_test(temp_dir=str(tmp_path / "home")) as instance:
        def train(machine: str) -> dg.ExecuteInProcessResult:
            return dg.materialize([build_policy(TASKS["mug-hang"])], partition_key=recipe, instance=instance,
                                  resources={"storage": StorageRoot(root=memory_root, cache=str(tmp_path / machine))},
                                  run_config={"ops": {"mug_hang__policy": {"config": settings}}}, raise_on_error=False)

        missing = train("machine_a")  # no store published yet: one line naming the URL
        message = next(e for e in missing.all_events if e.is_step_failure).step_failure_data.error.message
        assert f"{memory_root}/dataset/mug_hang/{recipe}: not published" in message

        store_dir = tmp_path / "dataset" / recipe
        write_synthetic_store(store_dir / "dataset.zarr", n_episodes=4, seed=0, steps=20, num_points=64,
                              task="mug-hang")
        publish_directory(store_dir, f"{memory_root}/dataset/mug_hang/{recipe}")

        # machine A: trains with the asset's mirror and is stopped at step 5 (after the checkpoint at 4)
        machine_a = StorageRoot(root=memory_root, cache=str(tmp_path / "machine_a"))
        store = load_store(machine_a.input_dir("dataset", "mug_hang", recipe) / "dataset.zarr")
        config = prepare_config(PolicyTrainingConfig(**settings).to_policy_config("mug-hang"), store)
        run_url = machine_a.location("policy_checkpoints", "mug_hang", recipe,
                                     f"{config.training_identity()}_{store.fingerprint}")
        mirror = CheckpointMirror(machine_a, run_url, tmp_path / "a_checkpoints")

        def stop_at_5(report) -> None:
            if report.step == 5:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            train_policy(store, config, tmp_path / "a_policy", checkpoint_dir=tmp_path / "a_checkpoints",
                         progress=stop_at_5, on_checkpoint=mirror.publish)
        assert published_children(run_url) == ["step_00000004"]  # step 2's removed once step 4 was up

        resumed = train("machine_b")
        assert resumed.success and _only(resumed)["resumed_from"] == 4 and _only(resumed)["steps"] == 6
        assert published_children(run_url) == []  # the run's checkpoints go once its policy is published
        assert not list((tmp_path / "machine_b").rglob("state.safetensors"))  # and its fetched copy at once
        policy = StorageRoot(root=memory_root, cache=str(tmp_path / "reader")).input_dir("policy", "mug_hang", recipe)
        whole = train_policy(store, config, tmp_path / "whole").folder
        import torch
        from safetensors.torch import load_file

        got, expected = load_file(str(policy / "policy.safetensors")), load_file(str(whole / "policy.safetensors"))
        assert got.keys() == expected.keys() and all(torch.equal(got[k], expected[k]) for k in got)
