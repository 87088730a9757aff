"""A new mesh's fixed cost: the content-addressed decomposition cache, the faster default decomposition, and
the generation speed-ups that must leave every recorded state as it was."""

from __future__ import annotations

import logging
import multiprocessing
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from affordgen_ops.sim.assets import fixture_asset
from affordgen_ops.sim.convex import (
    DEFAULT_DECOMPOSITION,
    FAST_DECOMPOSITION,
    LEGACY_DECOMPOSITION,
    TEAPOT_DECOMPOSITION,
    DecompositionConfig,
    cache_path,
    content_cache_path,
    convex_parts,
    default_decomposition,
    simplified,
    watertight_file,
)

FAST = DecompositionConfig(resolution=500, mcts_iterations=30, max_convex_hull=16)
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def collision_cache(tmp_path: Path, monkeypatch) -> Path:
    """Every test here gets its own collision cache (never the project's)."""
    cache = tmp_path / "collision_cache"
    monkeypatch.setenv("AFFORDGEN_COLLISION_CACHE", str(cache))
    return cache


def _hole_clearance(hulls: list[trimesh.Trimesh], point: np.ndarray) -> float:
    """Distance (m) from ``point`` to the nearest hull; negative when a hull contains it."""
    if any(h.contains(point[None])[0] for h in hulls):
        return -1.0
    _, distance, _ = trimesh.proximity.closest_point(trimesh.util.concatenate(hulls), point[None])
    return float(distance[0])


def test_the_same_mesh_in_another_folder_reads_the_collision_cache(tmp_path: Path, collision_cache: Path):
    first = fixture_asset("mug", tmp_path / "a", FAST)
    t0 = time.perf_counter()
    _, hulls = convex_parts(first.mesh_path, FAST)
    computed = time.perf_counter() - t0
    mesh_hash = __import__("hashlib").sha256(first.mesh_path.read_bytes()).hexdigest()
    central = content_cache_path(FAST.header(mesh_hash))
    assert central.is_relative_to(collision_cache) and central.exists()
    copy = tmp_path / "elsewhere" / "mug" / "mesh.obj"  # e.g. another --out
    copy.parent.mkdir(parents=True)
    shutil.copyfile(first.mesh_path, copy)
    t0 = time.perf_counter()
    path, again = convex_parts(copy, FAST)
    assert time.perf_counter() - t0 < max(computed / 5, 0.5)  # read back, not recomputed
    assert path == cache_path(copy) and path.read_bytes() == central.read_bytes()
    assert len(again) == len(hulls)
    assert not list(collision_cache.rglob("*.tmp*")), "an atomic write left a temporary file"


def test_a_settings_own_hulls_win_over_an_accepted_copy_next_to_the_mesh(tmp_path: Path):
    """A measurement with the earlier settings (``AFFORDGEN_DECOMPOSITION=legacy``) leaves its hulls next to
    the mesh; the next run with the fast settings, which accept those but have their own in the collision
    cache, gets its own."""
    mesh_path = fixture_asset("mug", tmp_path, FAST).mesh_path
    own, _ = convex_parts(mesh_path, FAST_DECOMPOSITION)
    own_bytes = own.read_bytes()
    convex_parts(mesh_path, LEGACY_DECOMPOSITION)  # the measurement's copy now lies next to the mesh
    assert b"mcts_iterations=150" in cache_path(mesh_path).read_bytes()[:600]
    path, _ = convex_parts(mesh_path, FAST_DECOMPOSITION)
    assert path.read_bytes() == own_bytes


def _decompose_in_child(mesh: str, cache: str) -> int:
    """In a fresh process: the hulls of ``mesh``; returns how many CoACD runs this process made."""
    import os

    os.environ["AFFORDGEN_COLLISION_CACHE"] = cache
    runs = []

    class Count(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if record.getMessage().startswith("CoACD on"):
                runs.append(1)

    logger = logging.getLogger("affordgen_ops.sim.convex")
    logger.setLevel(logging.INFO)
    logger.addHandler(Count())
    from affordgen_ops.sim.convex import convex_parts

    convex_parts(Path(mesh), FAST)
    return len(runs)


def test_concurrent_processes_decompose_a_mesh_once(tmp_path: Path, collision_cache: Path):
    meshes = []
    for k in range(2):  # one mesh's bytes, two folders (two outputs of the same mug)
        asset = fixture_asset("handbag", tmp_path / f"out{k}", FAST)
        meshes.append(str(asset.mesh_path))
    context = multiprocessing.get_context("spawn")
    with context.Pool(2) as pool:
        runs = pool.starmap(_decompose_in_child, [(m, str(collision_cache)) for m in meshes])
    assert sum(runs) == 1, runs  # one computed, the other waited on its lock and read it
    a, b = (cache_path(Path(m)).read_bytes() for m in meshes)
    assert a == b


@pytest.mark.parametrize("category", ["mug", "teapot"])
def test_the_category_defaults_accept_the_shipped_decompositions(tmp_path: Path, category: str, monkeypatch):
    """A bundled mesh's shipped hulls (the earlier settings) serve its category's default (the fast settings,
    the teapot's own): no CoACD run."""
    from affordgen_ops.canonical_store import canonicalise_entry
    from affordgen_ops.meshes.catalog import list_meshes

    key = f"{category}_000"
    if not (REPO / "data" / "collision" / category / f"{key}.coacd.ply").exists():
        pytest.skip("no shipped decompositions in this checkout")
    monkeypatch.delenv("AFFORDGEN_DECOMPOSITION", raising=False)
    entry = next(e for e in list_meshes(REPO / "data" / "meshes", category) if e.key == key)
    mesh_path = canonicalise_entry(entry, tmp_path / "canonical").mesh_path  # as the pipeline writes it
    t0 = time.perf_counter()
    path, hulls = convex_parts(mesh_path, default_decomposition(category))
    assert time.perf_counter() - t0 < 5.0 and len(hulls) > 3
    head = path.read_bytes()[:600]  # the shipped file's header, copied: the earlier settings
    assert b"mcts_iterations=150" in head and b"resolution=2000" in head and b"simplify_faces" not in head


def test_settings_without_simplification_keep_the_old_header():
    header = LEGACY_DECOMPOSITION.header("abc")
    assert header == ("affordgen-coacd mesh_sha256=abc, max_convex_hull=-1, mcts_iterations=150, "
                      "preprocess_mode=off, resolution=2000, seed=0, threshold=0.05")
    assert DecompositionConfig() == LEGACY_DECOMPOSITION  # explicit fields mean what they meant before
    assert "simplify_faces=800" in DecompositionConfig(simplify_faces=800).header("abc")
    assert DEFAULT_DECOMPOSITION == LEGACY_DECOMPOSITION  # convex_parts' own default is unchanged
    assert FAST_DECOMPOSITION.simplify_faces == 1500
    assert FAST_DECOMPOSITION.accepted() == (FAST_DECOMPOSITION, LEGACY_DECOMPOSITION)
    assert TEAPOT_DECOMPOSITION.accepted() == (TEAPOT_DECOMPOSITION, LEGACY_DECOMPOSITION)
    assert FAST.accepted() == (FAST,)


def test_an_open_shell_is_searched_one_cut_shallower_and_a_watertight_mesh_as_before(tmp_path: Path):
    """The fast settings' CoACD look-ahead is 2 on a mesh that is not watertight (a thin open shell: real
    mug_a, 107 hulls, 17-20 s at depth 3) and CoACD's 3 on a watertight one, whose header -- the cache key
    of every generated mug's and bag's hulls -- is the one of before the field existed."""
    open_mug = tmp_path / "open" / "mesh.obj"
    open_mug.parent.mkdir()
    shutil.copyfile(REPO / "data" / "real_meshes" / "mug_a.obj", open_mug)
    closed_mug = fixture_asset("mug", tmp_path / "closed", FAST).mesh_path
    assert not watertight_file(open_mug) and watertight_file(closed_mug)

    assert FAST_DECOMPOSITION.for_mesh(False).mcts_max_depth == 2
    assert FAST_DECOMPOSITION.for_mesh(True).header("abc") == (
        "affordgen-coacd mesh_sha256=abc, max_convex_hull=-1, mcts_iterations=30, preprocess_mode=off, "
        "resolution=500, seed=0, simplify_faces=1500, threshold=0.05")
    resolved = FAST_DECOMPOSITION.for_mesh(False)
    assert resolved.for_mesh(True) == resolved.for_mesh(False) == resolved  # resolved once and for all
    assert resolved.accepted() == (resolved, LEGACY_DECOMPOSITION)

    path, hulls = convex_parts(open_mug, FAST_DECOMPOSITION)
    header = path.read_bytes()[:600]
    assert b"mcts_max_depth=2" in header and b"open_shell_max_depth" not in header and len(hulls) > 10
    path, _ = convex_parts(closed_mug, FAST_DECOMPOSITION)
    assert b"mcts_max_depth" not in path.read_bytes()[:600]


def test_each_category_gets_its_default(monkeypatch):
    """The fast settings where they kept the yield (mug, handbag); the teapot its own; the earlier ones
    elsewhere; the variable overrides both ways."""
    from affordgen_ops.sim.assets import ObjectAsset

    monkeypatch.delenv("AFFORDGEN_DECOMPOSITION", raising=False)
    assert default_decomposition("mug") == default_decomposition("handbag") == FAST_DECOMPOSITION
    assert default_decomposition("teapot") == TEAPOT_DECOMPOSITION
    assert TEAPOT_DECOMPOSITION.simplify_faces == 1500 and TEAPOT_DECOMPOSITION.mcts_iterations == 30
    assert default_decomposition("knife") == default_decomposition("shoe") == LEGACY_DECOMPOSITION
    assert ObjectAsset("teapot", Path("t.obj"), {}).decomposition == TEAPOT_DECOMPOSITION
    assert ObjectAsset("mug", Path("m.obj"), {}).decomposition == FAST_DECOMPOSITION
    assert ObjectAsset("mug", Path("m.obj"), {}, decomposition=FAST).decomposition == FAST
    monkeypatch.setenv("AFFORDGEN_DECOMPOSITION", "legacy")
    assert default_decomposition("mug") == default_decomposition("teapot") == LEGACY_DECOMPOSITION
    monkeypatch.setenv("AFFORDGEN_DECOMPOSITION", "fast")
    assert default_decomposition("teapot") == FAST_DECOMPOSITION


def test_simplification_keeps_the_shape():
    from affordgen_ops.meshes.generators import generate

    mesh = generate("mug", 1000).mesh
    small = simplified(mesh, 800)
    assert len(small.faces) <= 800 < len(mesh.faces)
    np.testing.assert_allclose(small.bounds, mesh.bounds, atol=1.5e-3)
    distance = trimesh.proximity.closest_point(mesh, small.sample(500, seed=0))[1]
    assert float(np.max(distance)) < 2e-3
    assert simplified(small, 5000) is small  # fewer faces than asked: as it is


@pytest.mark.slow
def test_the_fast_decomposition_keeps_a_generated_mugs_hole_open(tmp_path: Path):
    """The fast settings on a benchmark mug (seed 1000): the handle's hole stays open, with a clearance
    within 3 mm of the mesh's own, in seconds."""
    from affordgen_ops.sim.assets import generated_asset

    asset = generated_asset("mug", 1000, tmp_path)
    hole = asset.keypoint("handle_hole")
    own = _hole_clearance([asset.load_mesh()], hole)
    t0 = time.perf_counter()
    _, hulls = convex_parts(asset.mesh_path, FAST_DECOMPOSITION)
    seconds = time.perf_counter() - t0
    clearance = _hole_clearance(hulls, hole)
    assert clearance > own - 3e-3, (clearance, own)
    assert seconds < 60.0  # about 5 s on a quiet core; generous for a loaded machine
    assert all(h.is_convex for h in hulls) and 3 < len(hulls) < 80


def test_batched_tcp_poses_match_one_by_one():
    from scipy.spatial.transform import Rotation

    from affordgen_ops.sim.scene import matrix_to_pq
    from affordgen_ops.trajectories.generate import _poses7

    rng = np.random.default_rng(0)
    mats = np.tile(np.eye(4), (50, 1, 1))
    mats[:, :3, :3] = Rotation.random(50, random_state=1).as_matrix()
    mats[:, :3, 3] = rng.normal(size=(50, 3))
    one_by_one = np.stack([np.concatenate(matrix_to_pq(m)) for m in mats])
    np.testing.assert_array_equal(_poses7(mats), one_by_one)


@pytest.mark.sim
def test_one_pass_contacts_record_what_the_pairwise_queries_do(tmp_path: Path):
    """The fast recorder and the earlier one, reading the same steps of a real scene, record the same."""
    from affordgen_ops.sim import make_env
    from affordgen_ops.sim.scene import REST_QPOS
    from affordgen_ops.trajectories.simcheck import Recorder, advance

    env = make_env("knife-cut", fixture_asset("knife", tmp_path, FAST), render_backend="none")
    try:
        env.reset(seed=0)
        fast, slow = Recorder(env, 8, fast=True), Recorder(env, 8, fast=False)
        action = np.r_[REST_QPOS[:7], -1.0].astype(np.float32)  # close the hand while the knife settles
        for _ in range(20):
            fast()
            slow()
            np.testing.assert_allclose(fast._step_forces(), slow._step_forces(), rtol=1e-5, atol=1e-5)
            advance(env, action)
        a, b = fast.arrays(), slow.arrays()
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        assert a["contact_table"].any()  # the knife rests on the table: contacts were read
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.slow
def test_speedups_leave_the_generated_trajectories_as_they_were(recorded_source, tmp_path: Path):
    """The same knife, pose and seed with the speed-ups on and off: the same outcome, plans and states."""
    import pyarrow.parquet as pq

    from affordgen_ops.trajectories.generate import GenerationConfig, generate_for_mesh

    source = recorded_source("knife-cut")
    knife = fixture_asset("knife", tmp_path / "fixture", FAST)
    tables = {}
    for fast in (False, True):
        out = tmp_path / f"fast_{fast}" / "trajectories.parquet"
        summary = generate_for_mesh("knife-cut", source, knife.mesh_path, knife.keypoints, 1, 0, out,
                                    mesh_name="fixture_knife", config=GenerationConfig(fast=fast))
        assert summary.attempts == 1
        tables[fast] = pq.read_table(out).to_pandas()
    before, after = tables[False], tables[True]
    assert len(before) == len(after) > 0
    for column in ("planned_qpos", "planned_ee_pose", "action", "qpos", "object_pose", "grasped", "contact_goal",
                   "contact_table", "success"):
        np.testing.assert_array_equal(np.stack(before[column].to_numpy()), np.stack(after[column].to_numpy()),
                                      err_msg=column)
