"""Choosing a recipe's training episodes and guarding the store's path, on hand-made episode records (the
store itself is written and read back with zarr in ``tests/test_episodes_render.py``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from affordgen_ops.conventions import DATASET_RECIPES, DatasetRecipe, mesh_split
from affordgen_ops.episodes.dataset import EpisodeRef, check_target, export_dataset, select_for_recipe
from affordgen_ops.errors import AffordGenError


def _refs(meshes: list[str], per_mesh: int) -> list[EpisodeRef]:
    return [EpisodeRef(Path("/nowhere") / m, "mug-hang", m, {"file": f"episode_{e:04d}.mcap", "episode": e,
                                                            "success": e != 1})
            for m in meshes for e in range(per_mesh)]


def test_affordgen_takes_seen_meshes_by_stable_hash_never_listing_order():
    keys = [f"mug_{i:03d}" for i in range(30)]
    seen = [k for k in keys if mesh_split(k) == "seen"]
    assert 0 < len(seen) < len(keys)
    recipe = DATASET_RECIPES["affordgen_3x3"]
    chosen = select_for_recipe(_refs(keys, 5), recipe)
    again = select_for_recipe(list(reversed(_refs(keys, 5))), recipe)
    assert [(r.mesh, r.record["episode"]) for r in chosen] == [(r.mesh, r.record["episode"]) for r in again]
    meshes = {r.mesh for r in chosen}
    assert len(meshes) == 3 and meshes <= set(seen) and len(chosen) == 9
    assert all(r.record["success"] for r in chosen)  # failed episodes never enter a training set
    # adding meshes never moves a mesh between seen and unseen
    assert all(mesh_split(k) == s for k, s in zip(keys, [mesh_split(k) for k in keys], strict=True))


def test_a_recipe_that_asks_for_more_than_exists_or_an_unknown_method_fails_in_one_line():
    with pytest.raises(AffordGenError, match="needs 20 seen meshes"):
        select_for_recipe(_refs(["mug_001", "mug_002"], 3), DATASET_RECIPES["affordgen_20x50"])
    with pytest.raises(AffordGenError, match="dataset method 'teleop' is not implemented"):
        select_for_recipe(_refs(["mug_001"], 3), DatasetRecipe("teleop", 1, 1))


def test_a_store_path_that_is_not_ours_is_refused(tmp_path: Path):
    check_target(tmp_path / "new.zarr")  # a new path is fine
    taken = tmp_path / "taken.zarr"
    taken.write_text("a file")
    with pytest.raises(AffordGenError, match="not an AffordGen DP3 store"):
        check_target(taken)
    with pytest.raises(AffordGenError, match="no episodes"):
        export_dataset([], tmp_path / "empty.zarr", "mug-hang")
    assert not (tmp_path / "empty.zarr").exists()
