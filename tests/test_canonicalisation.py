"""Canonicalisation: generated meshes in random raw poses come back to the canonical frame, in metres.

Real components throughout: generated meshes written to files in random poses (with ground-truth
sidecars), loaded back, canonicalised; the real meshes from the shared folder; the CLI entry point.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from affordgen_cli import main
from affordgen_ops.canonicalisation import (
    NOMINAL,
    CanonicalisationConfig,
    PoseCandidate,
    canonicalize,
    looks_unit_box,
    pick_unit,
    register_pose_estimator,
    rotation_error_deg,
)
from affordgen_ops.conventions import SIZE_RANGES, SizeRange
from affordgen_ops.meshes.generators import generate
from affordgen_ops.meshes.io import load_mesh
from affordgen_ops.meshes.library import write_generated
from affordgen_ops.sidecar import is_similarity, read_sidecar, read_sidecar_for, transform_points


def _raw_file(tmp_path: Path, category: str, seed: int, style: str = "units") -> Path:
    """A generated mesh written in a random raw pose, with its ground-truth sidecar beside it."""
    rng = np.random.default_rng(1000 + seed)
    return write_generated(generate(category, seed), tmp_path / f"{category}_{seed}.obj", rng, style)


def _truth(path: Path) -> tuple[np.ndarray, float]:
    matrix = read_sidecar_for(path).raw_to_canonical
    scale = float(abs(np.linalg.det(matrix[:3, :3])) ** (1 / 3))
    return matrix[:3, :3] / scale, scale


@pytest.mark.parametrize(("category", "seed"), [("mug", 3), ("teapot", 1), ("knife", 2)])
def test_random_pose_comes_back(tmp_path: Path, category: str, seed: int) -> None:
    path = _raw_file(tmp_path, category, seed)
    raw = load_mesh(path)
    result = canonicalize(raw, category)
    true_rotation, true_scale = _truth(path)
    assert rotation_error_deg(result.rotation, true_rotation, category) < 3.0
    assert result.scale == pytest.approx(true_scale, rel=1e-6)
    assert result.confidence > 0

    # the transform is a similarity and carries the input exactly onto the output
    assert is_similarity(result.raw_to_canonical)
    moved = transform_points(result.raw_to_canonical, raw.vertices)
    distance, _ = cKDTree(result.mesh.vertices).query(moved)
    assert distance.max() < 1e-9

    # resting on z = 0, footprint centred, in metres and within the category's size range
    lo, hi = result.mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-9)
    assert (lo[:2] + hi[:2]) == pytest.approx([0.0, 0.0], abs=1e-9)
    assert SIZE_RANGES[category].contains(result.quality.bbox_diagonal_m)
    assert result.quality.watertight and result.quality.components == 1


def test_same_input_same_answer(tmp_path: Path) -> None:
    raw = load_mesh(_raw_file(tmp_path, "mug", 5))
    assert np.array_equal(canonicalize(raw, "mug").raw_to_canonical, canonicalize(raw, "mug").raw_to_canonical)


@pytest.mark.parametrize(("factor", "unit", "metres"), [(1000.0, "mm", 0.001), (39.37, "in", 0.0254)])
def test_unit_pick_on_millimetre_and_inch_input(factor: float, unit: str, metres: float) -> None:
    mesh = generate("mug", 0).mesh.copy()
    mesh.apply_scale(factor)
    result = canonicalize(mesh, "mug")
    assert result.unit == unit
    assert result.scale == pytest.approx(metres)
    assert result.quality.bbox_diagonal_m == pytest.approx(np.linalg.norm(generate("mug", 0).mesh.extents), rel=2e-3)


def test_unit_box_input_gets_the_nominal_size(tmp_path: Path) -> None:
    path = _raw_file(tmp_path, "teapot", 2, style="unit_box")
    raw = load_mesh(path)
    assert looks_unit_box(raw.vertices)
    result = canonicalize(raw, "teapot")
    assert result.unit == NOMINAL
    assert result.quality.bbox_diagonal_m == pytest.approx(SIZE_RANGES["teapot"].nominal_m)
    assert rotation_error_deg(result.rotation, _truth(path)[0], "teapot") < 3.0


def test_pick_unit_rules() -> None:
    mug = SizeRange(0.09, 0.22)
    assert pick_unit(150.0, mug).unit == "mm"
    assert pick_unit(0.15, mug).unit == "m"
    assert pick_unit(14.0, mug).unit == "cm"
    assert pick_unit(5.0, mug).unit == "in"
    # nothing fits: scale to the nominal size
    choice = pick_unit(3.0, mug)
    assert choice.unit == NOMINAL and choice.diagonal_m == pytest.approx(mug.nominal_m)
    # several fit (15.7 cm or 15.7 in for a knife): the one nearer the nominal size in log space
    assert pick_unit(15.7, SizeRange(0.15, 0.40)).unit == "cm"


def test_size_range_is_configurable() -> None:
    mesh = generate("mug", 0).mesh.copy()
    mesh.apply_scale(100.0)  # a mug in centimetres...
    config = CanonicalisationConfig().with_size_range("mug", 1.0, 3.0)  # ...but the user says mugs are giants
    result = canonicalize(mesh, "mug", config)
    assert result.unit == "dm"


class _TrustTheFile:
    """A pose estimator that says the file is already canonical: the seam a learned estimator plugs into."""

    name = "identity"

    def estimate(self, mesh: trimesh.Trimesh, category: str) -> list[PoseCandidate]:
        return [PoseCandidate(np.eye(3), 1.0, "identity")]


def test_a_registered_estimator_is_used() -> None:
    register_pose_estimator("identity", _TrustTheFile)
    mesh = generate("knife", 0).mesh
    result = canonicalize(mesh, "knife", CanonicalisationConfig(estimator="identity"))
    assert result.estimator == "identity"
    assert np.allclose(result.rotation, np.eye(3))


def test_real_mug_in_millimetres(real_meshes: Path) -> None:
    result = canonicalize(load_mesh(real_meshes / "mug_c.obj"), "mug")
    assert result.unit == "mm"
    assert result.quality.extents_m[2] == pytest.approx(0.100, abs=0.002)  # upright: its height is 10 cm
    v = result.mesh.vertices
    plus, minus = v[v[:, 0] > 0.04], v[v[:, 0] < -0.04]
    assert np.ptp(plus[:, 1]) < 0.03 < 0.06 < np.ptp(minus[:, 1])  # the narrow handle at +x, the body at -x
    assert abs(plus[:, 1].mean()) < 0.003  # on the x axis
    assert result.candidates[0].terms["opening_up"] > 0.5


def test_real_knife_open_surface_in_pieces(real_meshes: Path) -> None:
    raw = load_mesh(real_meshes / "knife_a.obj")
    result = canonicalize(raw, "knife")
    assert not result.quality.watertight and result.quality.components > 1  # reported, not required
    extents = result.quality.extents_m
    assert extents[0] > 5 * extents[1] > 5 * extents[2]  # lying flat along x
    mesh = result.mesh
    handle = mesh.vertices[mesh.vertices[:, 0] < -0.08]
    blade = mesh.vertices[mesh.vertices[:, 0] > 0.05]
    assert np.ptp(handle[:, 2]) > 3 * np.ptp(blade[:, 2])  # the thick handle at -x, the blade at +x
    assert blade[:, 1].min() < handle[:, 1].min() - 0.005  # the edge drops below the handle at -y


def _run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_json_and_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _raw_file(tmp_path, "mug", 7)
    out_dir = tmp_path / "canonical"
    code, out, _ = _run_cli(["canonicalize", str(path), "--category", "mug", "--out", str(out_dir), "--json"], capsys)
    assert code == 0
    report = json.loads(out)
    matrix = np.asarray(report["raw_to_canonical"])
    assert matrix.shape == (4, 4) and is_similarity(matrix)
    for key in ("scale", "unit", "watertight", "components", "faces", "confidence", "bbox_diagonal_m", "candidates"):
        assert key in report, key
    assert report["sidecar_comparison"]["rotation_error_deg"] < 3.0

    written = read_sidecar(out_dir / f"{path.stem}.json")
    assert np.allclose(written.raw_to_canonical, np.eye(4))  # the written file is in the canonical frame
    truth = read_sidecar_for(path)
    for name, point in truth.keypoints_in_canonical().items():
        assert np.linalg.norm(written.keypoints[name] - point) < 0.003, name
    canonical = load_mesh(out_dir / f"{path.stem}.obj")
    assert canonical.bounds[0][2] == pytest.approx(0.0, abs=1e-6)


def test_cli_human_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _raw_file(tmp_path, "knife", 4)
    code, out, _ = _run_cli(["canonicalize", str(path), "--category", "knife"], capsys)
    assert code == 0
    assert "raw_to_canonical" in out and "confidence" in out


@pytest.mark.parametrize("content", [b"", b"not a mesh at all\n", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"])
def test_cli_bad_input_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes) -> None:
    path = tmp_path / "broken.obj"
    path.write_bytes(content)
    out_dir = tmp_path / "canonical"
    code, out, err = _run_cli(["canonicalize", str(path), "--category", "mug", "--out", str(out_dir), "--json"],
                              capsys)
    assert code != 0
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and "broken.obj" in err
    assert not out_dir.exists()
