"""Partition keys, splits and task specs: the contract every stage relies on."""

from __future__ import annotations

import re

import pytest

from affordgen_ops.conventions import (
    CATEGORIES,
    KEYPOINTS,
    TASKS,
    mesh_partition_key,
    mesh_split,
    slugify,
)

SAFE = re.compile(r"^[a-z0-9_-]+$")


@pytest.mark.parametrize(
    ("path", "key"),
    [("mug_003.obj", "mug_003"), ("mug_003.ply", "mug_003-ply"), ("mug_003.OBJ", "mug_003")],
)
def test_clean_names_keep_their_stem(path: str, key: str) -> None:
    assert mesh_partition_key(path) == key


@pytest.mark.parametrize(
    "path",
    ["my mug.obj", "Müg ☕.glb", "../../etc/passwd.obj", "sub/dir/mug.obj", "a..b.stl", "x" * 300 + ".obj", ".obj"],
)
def test_unsafe_names_become_safe_keys(path: str) -> None:
    key = mesh_partition_key(path)
    assert SAFE.match(key), key
    assert ".." not in key and "/" not in key
    assert len(key) <= 64 + 4 + 9


def test_keys_never_collide() -> None:
    names = ["a b.obj", "a_b.obj", "a-b.obj", "a_b.ply", "a_b_ply.obj", "A_B.obj", "sub/a_b.obj", "a b.ply"]
    keys = [mesh_partition_key(n) for n in names]
    assert len(set(keys)) == len(keys), dict(zip(names, keys, strict=True))


def test_slugify_folds_accents() -> None:
    assert slugify("Crème Brûlée") == "creme_brulee"


def test_split_is_a_fixed_function_of_the_key() -> None:
    keys = [f"mug_{i:03d}" for i in range(200)]
    first = {k: mesh_split(k) for k in keys}
    assert {k: mesh_split(k) for k in keys} == first
    unseen = sum(v == "unseen" for v in first.values())
    assert 30 < unseen < 90


def test_tasks_name_real_keypoints() -> None:
    expected = {"teapot-pour", "mug-hang", "knife-cut", "shoe-organize", "mug-pour", "handbag-hang", "saw-cut"}
    assert set(TASKS) == expected
    for task in TASKS.values():
        assert task.category in CATEGORIES and task.goal_category in CATEGORIES
        assert {task.affording_point, task.function_point} <= set(KEYPOINTS[task.category])
        assert {task.source_affording_point, task.source_function_point} <= set(KEYPOINTS[task.source_category])


def test_output_keys_of_two_files_of_one_name_differ_and_library_files_keep_their_key(tmp_path) -> None:
    """``affordgen generate`` names its output folders by ``mesh_output_key``: two ``mug_000.obj`` from two
    folders must not overwrite each other's results, and a library file keeps the pipeline's key."""
    from affordgen_ops.conventions import mesh_output_key

    library = tmp_path / "library"
    (library / "mug").mkdir(parents=True)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    files = [library / "mug" / "mug_000.obj", tmp_path / "a" / "mug_000.obj", tmp_path / "b" / "mug_000.obj"]
    keys = [mesh_output_key(f, library, "mug") for f in files]
    assert keys[0] == "mug_000"
    assert len(set(keys)) == 3 and all(k.startswith("mug_000-") for k in keys[1:])
    assert keys[1] == mesh_output_key(tmp_path / "a" / "." / "mug_000.obj", library, "mug")  # the same file, one key
