"""Simulated objects: canonical meshes and keypoints as assets, and the cached convex decomposition."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from affordgen_ops.errors import AffordGenError, MeshInputError
from affordgen_ops.sim.assets import asset_from_canonical, asset_from_mesh_file, fixture_asset
from affordgen_ops.sim.convex import DecompositionConfig, cache_path, convex_parts
from affordgen_ops.sim.fixtures import FIXTURES, fixture

FAST = DecompositionConfig(resolution=500, mcts_iterations=30, max_convex_hull=16)


@pytest.mark.parametrize("category", list(FIXTURES))
def test_fixtures_are_canonical_solids_with_keypoints(category):
    fx = fixture(category)
    lo, hi = fx.mesh.bounds
    assert fx.mesh.is_watertight and fx.mesh.volume > 0
    assert lo[2] == pytest.approx(0.0, abs=1e-9)
    assert (lo[:2] + hi[:2]) == pytest.approx([0.0, 0.0], abs=1e-9)


def test_decomposition_is_cached_beside_the_mesh(tmp_path: Path):
    asset = fixture_asset("mug", tmp_path, FAST)
    t0 = time.perf_counter()
    cache, hulls = convex_parts(asset.mesh_path, FAST)
    first = time.perf_counter() - t0
    assert cache == cache_path(asset.mesh_path) and cache.parent == asset.mesh_path.parent
    assert all(h.is_convex and h.volume > 0 for h in hulls) and len(hulls) > 3
    stamp = os.stat(cache).st_mtime_ns
    t0 = time.perf_counter()
    _, again = convex_parts(asset.mesh_path, FAST)
    assert time.perf_counter() - t0 < max(first / 5, 0.5)  # read back, not recomputed
    assert os.stat(cache).st_mtime_ns == stamp and len(again) == len(hulls)
    assert f"threshold={FAST.threshold}".encode() in cache.read_bytes()[:1000]


def test_the_mug_handle_keeps_its_hole(tmp_path: Path):
    """A prong through the hole's centre meets no hull: the decomposition did not fill the handle."""
    asset = fixture_asset("mug", tmp_path, FAST)
    _, hulls = convex_parts(asset.mesh_path, FAST)
    hole = asset.keypoint("handle_hole")
    prong = hole + np.linspace(-0.06, 0.06, 61)[:, None] * np.array([0.0, 1.0, 0.0])  # along the loop's axis
    for hull in hulls:
        assert not np.any(hull.contains(prong)), "a hull fills the handle's hole"


def test_a_changed_mesh_or_config_is_decomposed_again(tmp_path: Path):
    path = tmp_path / "block.obj"
    trimesh.creation.box(extents=(0.1, 0.04, 0.02)).export(path)
    cache, _ = convex_parts(path, FAST)
    stamp = os.stat(cache).st_mtime_ns
    trimesh.creation.box(extents=(0.12, 0.04, 0.02)).export(path)
    _, hulls2 = convex_parts(path, FAST)
    assert os.stat(cache).st_mtime_ns != stamp
    assert np.ptp(np.vstack([h.vertices for h in hulls2])[:, 0]) == pytest.approx(0.12, abs=1e-3)
    stamp = os.stat(cache).st_mtime_ns
    convex_parts(path, DecompositionConfig(threshold=0.08, resolution=500, mcts_iterations=30))
    assert os.stat(cache).st_mtime_ns != stamp


def test_missing_mesh_is_a_clear_error(tmp_path: Path):
    with pytest.raises(MeshInputError, match=r"nope\.obj: mesh file does not exist"):
        convex_parts(tmp_path / "nope.obj")


def _raw_copy(tmp_path: Path, category: str, with_keypoints: bool = True) -> tuple[Path, np.ndarray]:
    """The fixture in a raw frame (rotated, in millimetres, shifted) with a sidecar giving the truth."""
    from scipy.spatial.transform import Rotation

    fx = fixture(category)
    raw_from_canonical = np.eye(4)
    raw_from_canonical[:3, :3] = Rotation.from_euler("xyz", [80, -20, 35], degrees=True).as_matrix() * 1000.0
    raw_from_canonical[:3, 3] = [120.0, -40.0, 300.0]
    raw = fx.mesh.copy()
    raw.apply_transform(raw_from_canonical)
    path = tmp_path / f"{category}_raw.obj"
    raw.export(path)
    to_canonical = np.linalg.inv(raw_from_canonical)
    sidecar = {"category": category, "raw_to_canonical": to_canonical.tolist()}
    if with_keypoints:
        sidecar["keypoints"] = {
            k: (raw_from_canonical[:3, :3] @ v + raw_from_canonical[:3, 3]).tolist() for k, v in fx.keypoints.items()
        }
    path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path, to_canonical


def test_a_raw_mesh_with_a_sidecar_becomes_a_canonical_asset(tmp_path: Path):
    path, _ = _raw_copy(tmp_path, "mug")
    asset = asset_from_mesh_file(path, "mug", cache_dir=tmp_path / "cache")
    fx = fixture("mug")
    np.testing.assert_allclose(asset.load_mesh().bounds, fx.mesh.bounds, atol=1e-6)
    for k, v in fx.keypoints.items():
        np.testing.assert_allclose(asset.keypoint(k), v, atol=1e-6)
    assert asset.mesh_path.parent.parent == tmp_path / "cache" / "mug"


def test_a_mesh_without_keypoints_is_refused(tmp_path: Path):
    path, _ = _raw_copy(tmp_path, "knife", with_keypoints=False)
    with pytest.raises(MeshInputError, match="no keypoints"):
        asset_from_mesh_file(path, "knife", cache_dir=tmp_path / "cache")


def test_bad_keypoints_are_refused(tmp_path: Path):
    fx = fixture("teapot")
    path = tmp_path / "teapot.obj"
    fx.mesh.export(path)
    missing = {k: v for k, v in fx.keypoints.items() if k != "spout_tip"}
    with pytest.raises(MeshInputError, match="keypoints missing for a teapot: spout_tip"):
        asset_from_canonical(path, "teapot", missing)
    far = dict(fx.keypoints, spout_tip=np.array([0.5, 0.0, 0.1]))
    with pytest.raises(MeshInputError, match=r"'spout_tip' .* lies off the mesh"):
        asset_from_canonical(path, "teapot", far)
    with pytest.raises(AffordGenError, match="unknown manipulated category"):
        asset_from_canonical(path, "cup", fx.keypoints)
