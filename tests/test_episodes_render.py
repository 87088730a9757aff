"""The episodes stage with the real simulator, the real renderer and real files.

One knife-cut source demonstration (the shared ``recorded_source`` fixture, expert, seed 0) is trimmed
by hand to its last 30 steps before the skill and its skill segment, and given its camera clouds by the
environment's own camera (SAPIEN, ``reference.with_camera_clouds``). Its own trajectory is then rendered
as an episode: the ray caster against SAPIEN on the same states (robot and object, mean Chamfer under
3 mm), the synthesised cloud against the environment camera's, the MCAP and the zarr store read back,
the command line, and ``<task>/episodes`` / ``<task>/dataset`` on a real SQLite instance.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sapien")

from scipy.spatial import cKDTree

from affordgen_ops.demos import DemoAnnotations, SkillSegment, read_demo, write_demo
from affordgen_ops.episodes.assemble import crop_mask, observation_from_camera
from affordgen_ops.episodes.render import RenderConfig, read_record, render_episodes
from affordgen_ops.episodes.source_trajectory import write_demo_trajectory
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim.camera import NUM_POINTS, SEGMENT_GOAL, SEGMENT_OBJECT, SEGMENT_ROBOT, process_point_cloud

TASK = "knife-cut"
BEFORE_SKILL = 30
STATE_FIELDS = ("qpos", "qvel", "ee_pose", "gripper_width", "gripper_command", "action", "object_pose", "goal_pose",
                "points", "point_rgb", "point_segment")
pytestmark = pytest.mark.sim


def chamfer_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric mean nearest-neighbour distance (mm)."""
    return 1e3 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()) / 2


def cut(demo, steps: slice, skill: tuple[int, int]):
    """The demonstration's ``steps`` only, its skill segment at ``skill`` (steps of the cut)."""
    return dataclasses.replace(demo, **{f: getattr(demo, f)[steps] for f in STATE_FIELDS},
                               annotations=dataclasses.replace(demo.annotations,
                                                               segments=[SkillSegment(0, 0, *skill)]))


@dataclasses.dataclass
class Source:
    demos: Path  #: folder of the clouded, trimmed source demonstration
    path: Path
    mesh: Path
    parquet: Path  #: its own trajectory, one episode
    replay: object  #: a ReplayCamera on the source's scene


@pytest.fixture(scope="module")
def source(recorded_source, tmp_path_factory) -> Source:
    from affordgen_ops.episodes.reference import ReplayCamera, demo_asset, with_camera_clouds
    from affordgen_ops.task_source import source_demo_paths

    demo_path = source_demo_paths(recorded_source(TASK))[0]
    demo = read_demo(demo_path)
    seg = demo.annotations.segments[0]
    start = seg.skill_start - BEFORE_SKILL
    trimmed = cut(demo, slice(start, seg.skill_end), (BEFORE_SKILL, seg.skill_end - start))
    assert isinstance(trimmed.annotations, DemoAnnotations)
    root = tmp_path_factory.mktemp("episodes_source")
    clouded = with_camera_clouds(trimmed, demo_path)
    path = write_demo(clouded, root / "demos" / "source.mcap")
    mesh = demo_asset(demo, demo_path).mesh_path
    parquet = write_demo_trajectory(clouded, path.name, "knife_src", mesh, root / "trajectories.parquet",
                                    keypoints=demo.mesh.get("keypoints"))
    replay = ReplayCamera(TASK, demo_asset(demo, demo_path), seed=int(demo.seed or 0))
    yield Source(root / "demos", path, mesh, parquet, replay)
    replay.close()


@pytest.fixture(scope="module")
def rendered(source: Source, tmp_path_factory):
    out = tmp_path_factory.mktemp("episodes") / "knife_src"
    return render_episodes(TASK, source.parquet, source.demos, out, RenderConfig())


def test_the_ray_casters_camera_is_the_environments(source: Source):
    from affordgen_ops.episodes.pinhole import Pinhole

    params = source.replay.u.scene.sensors["front"].get_params()
    pinhole = Pinhole(source.replay.u.camera_spec)
    assert np.allclose(params["intrinsic_cv"][0].numpy(), pinhole.intrinsic, atol=1e-3)
    gl = pinhole.cam2world_cv @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV axes -> OpenGL axes
    assert np.allclose(params["cam2world_gl"][0].numpy(), gl, atol=1e-5)


def test_robot_and_object_agree_with_sapiens_camera_within_3_mm(source: Source):
    """Same recorded states, both renderers, the goal moved out of sight (the ray caster does not render it:
    its points come from the source)."""
    from affordgen_ops.episodes.cousin import CousinRenderer

    demo = read_demo(source.path)
    cousin = CousinRenderer(source.mesh)
    away = np.array([0.0, 0.0, -5.0, 1.0, 0.0, 0.0, 0.0])
    results = []
    for t in np.linspace(0, demo.num_steps - 1, 4).astype(int):
        source.replay.set_state(demo.qpos[t], demo.object_pose[t], away)
        xyz, seg = source.replay.raw()
        keep = crop_mask(xyz)
        # the evaluator's observation is the environment's own processing of the same camera cloud
        assert np.array_equal(observation_from_camera(xyz, seg), process_point_cloud(xyz, None, seg).xyz)
        view = cousin.view(demo.qpos[t], demo.object_pose[t])
        mine = crop_mask(view.xyz)
        for label in (SEGMENT_ROBOT, SEGMENT_OBJECT):
            a, b = xyz[keep & (seg == label)], view.xyz[mine & (view.segment == label)]
            assert len(a) > 50 and abs(len(b) - len(a)) <= 0.05 * len(a), (t, label, len(a), len(b))
            results.append(chamfer_mm(a, b))
            assert results[-1] < 3.0, (t, label, results[-1])
    print(f"ray caster vs SAPIEN: mean Chamfer {np.mean(results):.2f} mm, max {np.max(results):.2f} mm")


def test_the_synthesised_cloud_matches_the_environment_cameras(source: Source, rendered):
    """The source's own trajectory rendered as an episode, beside the cloud the environment's camera recorded
    for it: the same share of robot/object/goal points, and the clouds close (the gap docs/episodes.md reports)."""
    camera = read_demo(source.path)
    ours = read_demo(rendered.files[0])
    assert ours.points.shape == camera.points.shape == (camera.num_steps, NUM_POINTS, 3)
    chamfers, shares = [], []
    for t in range(camera.num_steps):
        chamfers.append(chamfer_mm(camera.points[t], ours.points[t]))
        shares.append([np.mean(ours.point_segment[t] == s) - np.mean(camera.point_segment[t] == s)
                       for s in (SEGMENT_ROBOT, SEGMENT_OBJECT, SEGMENT_GOAL)])
    shares = np.abs(shares)
    print(f"synthesised vs env camera: Chamfer mean {np.mean(chamfers):.1f} mm (max {np.max(chamfers):.1f}); "
          f"segment share gap mean {shares.mean(axis=0).round(3).tolist()} max {shares.max(axis=0).round(3).tolist()}")
    assert np.mean(chamfers) < 8.0 and np.max(chamfers) < 12.0  # seen: 4.5 mean, 5.3 max
    assert shares.max() < 0.05  # seen: 0.014


def test_the_episode_mcap_reads_back(source: Source, rendered):
    import pyarrow.parquet as pq

    assert len(rendered.episodes) == 1 and rendered.frames == read_demo(source.path).num_steps
    demo = read_demo(rendered.files[0])
    table = pq.read_table(source.parquet).to_pandas()
    assert demo.task == TASK and demo.points.shape == (len(table), NUM_POINTS, 3) and demo.points.dtype == np.float32
    assert np.allclose(demo.qpos, np.stack(table.qpos), atol=1e-6)
    assert np.allclose(demo.action, np.stack(table.action), atol=1e-6)
    assert {SEGMENT_ROBOT, SEGMENT_OBJECT, SEGMENT_GOAL} <= set(np.unique(demo.point_segment).tolist())
    assert (demo.annotations.skill_start, demo.annotations.skill_end) == (BEFORE_SKILL, len(table))
    provenance = demo.extra["provenance"]
    assert provenance["source_demo"]["sha256"] and provenance["mesh"]["content_hash"]
    record = read_record(rendered.out_dir)
    assert record["episodes"][0]["file"] == rendered.files[0].name and record["frames"] == len(table)
    frames = record["episodes"][0]["goal_frames"]
    assert frames["skill"] == [[BEFORE_SKILL, len(table) - 1]] and frames["outside_skill"] < BEFORE_SKILL
    assert (rendered.out_dir / "frame.png").read_bytes()[:4] == b"\x89PNG"


def test_a_source_without_camera_clouds_fails_in_one_line_and_leaves_nothing(source: Source, tmp_path: Path):
    bare = read_demo(source.path)
    bare = dataclasses.replace(bare, points=np.zeros((bare.num_steps, 0, 3), np.float32),
                               point_rgb=np.zeros((bare.num_steps, 0, 3), np.uint8),
                               point_segment=np.zeros((bare.num_steps, 0), np.uint8))
    write_demo(bare, tmp_path / "demos" / source.path.name)
    out = tmp_path / "out"
    with pytest.raises(AffordGenError, match="no camera cloud") as info:
        render_episodes(TASK, source.parquet, tmp_path / "demos", out)
    assert "\n" not in str(info.value) and not out.exists()
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


def test_zarr_store_reads_back_in_dp3s_layout(rendered, tmp_path: Path):
    import zarr

    from affordgen_ops.episodes.dataset import episode_refs, export_dataset

    refs = episode_refs([rendered.out_dir, rendered.out_dir], TASK)  # the same folder twice: two episodes
    store = tmp_path / "dataset.zarr"
    summary = export_dataset(refs, store, TASK, {"recipe": "test"})
    n = rendered.frames
    assert (summary.episodes, summary.frames) == (2, 2 * n)
    root = zarr.open(str(store), mode="r")
    cloud, state, action = root["data/point_cloud"], root["data/state"], root["data/action"]
    assert cloud.shape == (2 * n, NUM_POINTS, 3) and cloud.dtype == np.float32 and cloud.chunks == (100, NUM_POINTS, 3)
    assert state.shape == (2 * n, 9) and action.shape == (2 * n, 8) and state.dtype == action.dtype == np.float32
    assert root["meta/episode_ends"][:].tolist() == [n, 2 * n] and root["meta/episode_ends"].dtype == np.int64
    assert cloud.compressor.cname == "zstd" and cloud.compressor.clevel == 3
    demo = read_demo(rendered.files[0])
    assert np.allclose(cloud[n:], demo.points) and np.allclose(action[:n], demo.action)
    attrs = dict(root.attrs)
    assert attrs["task"] == TASK and attrs["recipe"] == "test" and attrs["split"]["seen"] == ["knife_src"]
    assert attrs["episodes"][0]["source_demo"]["sha256"] and attrs["state"]["dim"] == 9
    # a path that is not ours is refused, untouched; ours is replaced
    foreign = tmp_path / "foreign.zarr"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(AffordGenError, match="not an AffordGen DP3 store"):
        export_dataset(refs, foreign, TASK)
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]
    assert export_dataset(refs[:1], store, TASK).frames == n
    assert zarr.open(str(store), mode="r")["meta/episode_ends"][:].tolist() == [n]


def test_cli_render_and_export_print_json(source: Source, tmp_path: Path, capsys):
    import zarr

    from affordgen_cli import main

    out = tmp_path / "episodes"
    code = main(["episodes", "render", "--task", TASK, "--trajectories", str(source.parquet), "--out", str(out),
                 "--source", str(source.demos.parent), "--json"])
    printed = json.loads(capsys.readouterr().out)
    assert code == 0 and printed["episodes"] == 1 and printed["frames"] > 0 and printed["frames_per_s"] > 0
    assert [Path(f).name for f in printed["files"]] == ["episode_0000.mcap"]
    code = main(["dataset", "export", "--task", TASK, "--episodes", str(out), "--out", str(tmp_path / "d.zarr"),
                 "--json"])
    printed_export = json.loads(capsys.readouterr().out)
    assert code == 0 and printed_export["episodes"] == 1 and printed_export["frames"] == printed["frames"]
    assert zarr.open(printed_export["store"], mode="r")["data/point_cloud"].shape[0] == printed["frames"]
    code = main(["episodes", "render", "--task", TASK, "--trajectories", str(tmp_path / "none.parquet"), "--out",
                 str(tmp_path / "x")])
    assert code == 2 and "none.parquet" in capsys.readouterr().err


@pytest.mark.slow
def test_assets_on_a_sqlite_instance_render_only_the_new_mesh(source: Source, tmp_path: Path, monkeypatch):
    """``<task>/episodes`` per mesh partition and ``<task>/dataset`` (affordgen_3x3) on a real instance."""
    import shutil

    import dagster as dg
    import zarr

    from affordgen_ops.conventions import TASKS, mesh_split
    from assets.dataset import build_dataset
    from assets.episodes import build_episodes
    from assets.resources import StorageRoot

    home = tmp_path / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    monkeypatch.setenv("DAGSTER_HOME", str(home))
    storage = tmp_path / "storage"
    shutil.copytree(source.demos, storage / "source_demos" / TASK / "demos")
    meshes = [k for k in (f"knife_{i:03d}" for i in range(40)) if mesh_split(k) == "seen"][:3]
    short = cut(read_demo(source.path), slice(BEFORE_SKILL - 8, BEFORE_SKILL + 12), (8, 20))  # 8 steps, 12 of skill
    for key in meshes:
        write_demo_trajectory(short, source.path.name, key, source.mesh,
                              storage / "trajectories" / "knife_cut" / key / "trajectories.parquet", episodes=3)
    task = TASKS[TASK]
    episodes_def, dataset_def = build_episodes(task), build_dataset(task)
    resources = {"storage": StorageRoot(root=str(storage))}
    instance = dg.DagsterInstance.get()
    assert "sqlite" in type(instance.event_log_storage).__name__.lower()

    def materialise(key: str) -> dg.ExecuteInProcessResult:
        instance.add_dynamic_partitions("meshes_knife", [key])
        return dg.materialize([episodes_def], partition_key=key, instance=instance, resources=resources,
                              raise_on_error=False)

    assert materialise(meshes[0]).success and materialise(meshes[1]).success
    first = {p.name: p.stat().st_mtime_ns for p in (storage / "episodes" / "knife_cut" / meshes[0]).iterdir()}
    result = materialise(meshes[2])  # the new mesh: only its partition runs
    assert result.success
    events = [e.materialization.partition for e in result.get_asset_materialization_events()]
    assert events == [meshes[2]]
    assert {p.name: p.stat().st_mtime_ns for p in (storage / "episodes" / "knife_cut" / meshes[0]).iterdir()} == first
    meta = result.get_asset_materialization_events()[0].materialization.metadata
    assert meta["episodes"].value == 3 and meta["frames"].value == 60 and meta["frame"].value.startswith("![knife-cut/")
    # a partition without trajectories fails alone, in one line, writing nothing
    missing = materialise("knife_999")
    assert not missing.success and not (storage / "episodes" / "knife_cut" / "knife_999").exists()
    dataset = dg.materialize([dataset_def], partition_key="affordgen_3x3", instance=instance, resources=resources,
                             raise_on_error=False)
    assert dataset.success
    path = dataset.get_asset_materialization_events()[0].materialization.metadata["path"].value
    assert path == str(storage / "dataset" / "knife_cut" / "affordgen_3x3" / "dataset.zarr")
    root = zarr.open(path, mode="r")
    assert root["meta/episode_ends"][:].tolist() == list(range(20, 181, 20))
    assert sorted(root.attrs["split"]["train"]) == sorted(meshes) and os.path.isdir(path)
