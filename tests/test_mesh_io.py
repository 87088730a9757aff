"""Loading user mesh files: every real format works, and bad input gives one clear line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from affordgen_ops.errors import MeshInputError
from affordgen_ops.meshes.io import load_mesh
from affordgen_ops.sidecar import read_sidecar


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.1, 0.08, 0.12))


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb", "off"])
def test_every_format_loads(tmp_path: Path, ext: str) -> None:
    path = tmp_path / f"box.{ext}"
    _box().export(path)
    mesh = load_mesh(path)
    assert len(mesh.faces) == 12
    assert mesh.is_watertight


def test_real_meshes_load(real_meshes: Path) -> None:
    for path in sorted(real_meshes.glob("*.obj")):
        mesh = load_mesh(path)
        assert len(mesh.faces) > 100, path.name


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


BOX = _box()


@pytest.mark.parametrize(
    ("name", "make", "problem"),
    [
        ("empty.obj", lambda p: p.write_bytes(b""), "empty"),
        ("noise.obj", lambda p: p.write_bytes(bytes(range(256)) * 8), "no triangles"),
        ("noise.stl", lambda p: p.write_bytes(b"\x00\xff" * 300), "not a readable STL"),
        ("noise.glb", lambda p: p.write_bytes(b"glTF" + b"\x13" * 100), "not a readable GLB"),
        ("nan.obj", lambda p: _write_obj(p, np.where(np.arange(24).reshape(8, 3) == 4, np.nan, BOX.vertices),
                                         BOX.faces), "NaN or infinite"),
        ("inf.obj", lambda p: _write_obj(p, np.where(np.arange(24).reshape(8, 3) == 4, np.inf, BOX.vertices),
                                         BOX.faces), "NaN or infinite"),
        ("flat.obj", lambda p: _write_obj(p, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]),
                                          np.array([[0, 1, 2], [1, 3, 2]])), "plane"),
        ("zero_area.obj", lambda p: _write_obj(p, np.zeros((3, 3)) + [1, 2, 3], np.array([[0, 1, 2]])),
         "degenerate"),
        ("huge.obj", lambda p: _write_obj(p, BOX.vertices * 1e9, BOX.faces), "absurd size"),
        ("mesh.txt", lambda p: p.write_text("hello"), "unsupported mesh format"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path: Path, name: str, make, problem: str) -> None:
    path = tmp_path / name
    make(path)
    with pytest.raises(MeshInputError) as info:
        load_mesh(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(name), message
    assert problem in message, message


@pytest.mark.parametrize("name", ["my mug.obj", "müg ☕.obj", "..weird..obj"])
def test_odd_file_names_load(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    _box().export(path)
    assert len(load_mesh(path).faces) == 12


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("{not json", "unreadable sidecar JSON"),
        ('{"keypoints": {"a": [1, 2]}}', "three finite numbers"),
        ('{"keypoints": {"a": [1, 2, NaN]}}', "unreadable sidecar JSON"),
        ('{"raw_to_canonical": [[1, 0], [0, 1]]}', "4x4"),
        ('{"raw_to_canonical": [[0,0,0,0],[0,0,0,0],[0,0,0,0],[0,0,0,1]]}', "invertible"),
        ("[1, 2, 3]", "JSON object"),
    ],
)
def test_bad_sidecars_are_one_clear_line(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "mug_000.json"
    path.write_text(text)
    with pytest.raises(MeshInputError) as info:
        read_sidecar(path)
    assert problem in str(info.value) and "\n" not in str(info.value)


def test_a_mesh_error_crosses_process_boundaries():
    """A worker pool or a Dask worker sends it back pickled: it must arrive whole, not break the pool."""
    import pickle

    error = pickle.loads(pickle.dumps(MeshInputError(Path("library/mug.obj"), "no triangles to decompose")))
    assert isinstance(error, MeshInputError) and error.path == Path("library/mug.obj")
    assert str(error) == "mug.obj: no triangles to decompose"
