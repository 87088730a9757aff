"""Procedural mesh generators and the library writer: real meshes, real files, real ray queries."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from affordgen_cli import main as cli_main
from affordgen_ops.conventions import CATEGORIES, KEYPOINTS, MANIPULATED_CATEGORIES, SIZE_RANGES
from affordgen_ops.errors import AffordGenError
from affordgen_ops.meshes.generators import FAMILIES, GeneratorError, generate, generate_from_params, sample_params
from affordgen_ops.meshes.io import load_mesh
from affordgen_ops.meshes.library import (
    UNITS,
    generate_library,
    random_raw_transform,
    write_generated,
)
from affordgen_ops.sidecar import is_similarity, read_sidecar_for, transform_points

SEEDS = (0, 7)
#: Keypoints that lie in the air by definition (a hole's or an opening's centre).
IN_AIR = {"handle_hole", "spout_tip", "rim_center"}
#: Keypoints inside the material by definition (centre of a handle's or a blade's section).
IN_MATERIAL = {"handle_center", "blade_mid"}


@pytest.fixture(scope="module")
def generated() -> dict[tuple[str, int], object]:
    return {(c, s): generate(c, s) for c in CATEGORIES for s in SEEDS}


def _distance(mesh: trimesh.Trimesh, point: np.ndarray) -> float:
    _, dist, _ = trimesh.proximity.closest_point(mesh, np.asarray(point)[None])
    return float(dist[0])


def _ray_hits(mesh: trimesh.Trimesh, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    locations, _, _ = mesh.ray.intersects_location(np.asarray(origin)[None], np.asarray(direction)[None],
                                                   multiple_hits=True)
    return locations


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_one_watertight_body_in_canonical_frame(generated, category: str, seed: int) -> None:
    gen = generated[(category, seed)]
    mesh = gen.mesh
    assert mesh.is_watertight and mesh.is_volume
    assert mesh.body_count == 1
    assert 150 <= len(mesh.faces) <= 8000
    lo, hi = mesh.bounds
    assert abs(lo[2]) < 1e-9, "rests on z = 0"
    assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9), "footprint centred on x = y = 0"
    diagonal = float(np.linalg.norm(hi - lo))
    assert SIZE_RANGES[category].contains(diagonal), f"{category} diagonal {diagonal:.3f} m"


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_keypoints_where_their_definitions_put_them(generated, category: str, seed: int) -> None:
    gen = generated[(category, seed)]
    assert set(gen.keypoints) == set(KEYPOINTS[category])
    for name, point in gen.keypoints.items():
        assert point.shape == (3,) and np.all(np.isfinite(point))
        dist = _distance(gen.mesh, point)
        inside = bool(gen.mesh.contains(point[None])[0])
        if name in IN_AIR:
            assert not inside and dist > 0.002, f"{name} must be in the opening, not in material ({dist:.4f} m)"
        elif name in IN_MATERIAL:
            assert inside or dist < 5e-4, f"{name} must be inside the part ({dist:.4f} m)"
        else:
            assert dist < 5e-4, f"{name} must lie on the surface ({dist:.4f} m)"


@pytest.mark.parametrize("seed", SEEDS)
def test_mug_handle_hole_is_a_real_hole(generated, seed: int) -> None:
    gen = generated[("mug", seed)]
    mesh, kp = gen.mesh, gen.keypoints
    assert mesh.euler_number == 0, "a mug with a handle is genus 1"
    hole = kp["handle_hole"]
    assert len(_ray_hits(mesh, hole - [0, 0.5, 0], [0, 1, 0])) == 0, "one can see through the handle's hole"
    assert kp["handle_grip"][0] > hole[0] > 0, "+x toward the handle; the grip is outside the hole"
    assert kp["pour_lip"][0] < 0 and np.isclose(kp["pour_lip"][2], mesh.bounds[1][2]), "rim opposite the handle"
    # Flat closed base, cavity open at the top: from above, the first surface on the axis is the inner bottom.
    top_down = _ray_hits(mesh, [0, 0, 1.0], [0, 0, -1])
    assert len(top_down) == 2 and 0.004 < top_down[:, 2].max() < 0.02
    assert np.isclose(top_down[:, 2].min(), 0.0, atol=1e-9)


@pytest.mark.parametrize("category", ["cup", "mug"])
def test_vessels_are_hollow(generated, category: str) -> None:
    mesh = generated[(category, 0)].mesh
    assert mesh.volume < 0.5 * mesh.convex_hull.volume


def test_teapot_lid_knob_spout_and_handle(generated) -> None:
    gen = generated[("teapot", 0)]
    mesh, kp = gen.mesh, gen.keypoints
    assert mesh.euler_number == 0, "the handle's loop is the teapot's one hole"
    assert kp["spout_tip"][0] > 0 > kp["handle_grip"][0], "spout at +x, handle at -x"
    axis = mesh.vertices[np.argmax(mesh.vertices[:, 2])][:2]  # the knob's top lies on the body's axis
    assert kp["spout_tip"][0] > axis[0] > kp["handle_grip"][0]
    assert np.isclose(_ray_hits(mesh, [*axis, -1.0], [0, 0, 1])[:, 2].min(), 0.0, atol=1e-9), "flat base"
    knob_edge = _ray_hits(mesh, [axis[0] + 0.6 * gen.params["knob_size"], axis[1], 1.0], [0, 0, -1])
    assert knob_edge[:, 2].max() > mesh.bounds[1][2] - 2 * gen.params["knob_size"] - 0.01, "a knob on the lid"
    assert _distance(mesh, kp["spout_tip"]) < gen.params["spout_tip_radius"] + 1e-3


@pytest.mark.parametrize("seed", SEEDS)
def test_handbag_hangs_by_an_open_handle(generated, seed: int) -> None:
    gen = generated[("handbag", seed)]
    mesh, kp = gen.mesh, gen.keypoints
    assert mesh.euler_number == 0
    assert np.isclose(kp["handle_grip"][2], mesh.bounds[1][2], atol=1e-3), "the handle is on top"
    assert len(_ray_hits(mesh, kp["handle_hole"] - [0, 0.5, 0], [0, 1, 0])) == 0


def _thickness(mesh: trimesh.Trimesh, x: float, y: float) -> float:
    hits = _ray_hits(mesh, [x, y, 1.0], [0, 0, -1])
    return float(hits[:, 2].max() - hits[:, 2].min()) if len(hits) >= 2 else 0.0


@pytest.mark.parametrize("category", ["knife", "saw"])
@pytest.mark.parametrize("seed", SEEDS)
def test_blades_are_wedges_with_the_edge_toward_minus_y(generated, category: str, seed: int) -> None:
    gen = generated[(category, seed)]
    mesh, kp = gen.mesh, gen.keypoints
    edge, mid = kp["blade_edge_mid"], kp["blade_mid"]
    assert edge[1] < mid[1], "cutting edge toward -y"
    assert mid[0] > kp["handle_center"][0], "blade toward +x"
    spine_side = mid + 0.8 * (mid - edge)
    edge_side = edge + 0.15 * (mid - edge)
    assert _thickness(mesh, edge_side[0], edge_side[1]) < 0.75 * _thickness(mesh, spine_side[0], spine_side[1])
    handle = _thickness(mesh, kp["handle_center"][0], kp["handle_center"][1])
    assert handle > 4 * _thickness(mesh, mid[0], mid[1]), "the handle is much thicker than the blade"


def test_shoes_come_as_mirrored_pairs() -> None:
    left = generate("shoe", 3, overrides={"side": "left"})
    right = generate("shoe", 3, overrides={"side": "right"})
    assert left.params["side"] == "left" and right.params["side"] == "right"
    mirror = np.array([1.0, -1.0, 1.0])
    assert np.allclose(left.mesh.bounds[:, [0, 2]], right.mesh.bounds[:, [0, 2]])
    assert np.isclose(left.mesh.volume, right.mesh.volume)
    for name in KEYPOINTS["shoe"]:
        assert np.allclose(left.keypoints[name], right.keypoints[name] * mirror, atol=1e-6)
    kp = right.keypoints
    assert kp["toe_tip"][0] > kp["sole_center"][0] > kp["heel_grip"][0], "+x toward the toe"
    assert kp["heel_grip"][2] > kp["sole_center"][2]


@pytest.mark.parametrize("category", MANIPULATED_CATEGORIES)
def test_at_least_six_parameters_change_the_geometry(category: str) -> None:
    base = sample_params(category, 0)
    reference = generate_from_params(category, base).mesh
    changed = []
    for field in dataclasses.fields(base):
        value = getattr(base, field.name)
        other = next((getattr(sample_params(category, s), field.name) for s in range(1, 40)
                      if getattr(sample_params(category, s), field.name) != value), None)
        if other is None:
            continue
        mesh = generate_from_params(category, dataclasses.replace(base, **{field.name: other})).mesh
        assert mesh.is_watertight and mesh.body_count == 1, f"{category}.{field.name}={other!r} breaks the mesh"
        same = (len(mesh.vertices) == len(reference.vertices) and np.allclose(mesh.vertices, reference.vertices))
        if not same:
            changed.append(field.name)
    assert len(changed) >= 6, f"{category}: only {changed} change the geometry"


def test_deterministic_by_seed() -> None:
    a, b = generate("teapot", 11), generate("teapot", 11)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert a.params == b.params
    assert generate("teapot", 12).params != a.params


def test_unknown_category_and_parameters_are_refused() -> None:
    with pytest.raises(GeneratorError, match="unknown category"):
        generate("spoon", 0)
    with pytest.raises(GeneratorError, match="unknown parameter"):
        generate("shoe", 0, overrides={"colour": "red"})
    with pytest.raises(GeneratorError, match="side must be one of"):
        generate("shoe", 0, overrides={"side": "middle"})
    with pytest.raises(GeneratorError, match="non-negative"):
        generate("mug", -1)
    assert set(FAMILIES) == set(CATEGORIES)


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_library_is_byte_identical_and_named_by_index(tmp_path: Path) -> None:
    first = generate_library("mug", 2, 5, tmp_path / "a")
    generate_library("mug", 2, 5, tmp_path / "b")
    assert [p.name for p in first] == ["mug_000.obj", "mug_001.obj"]
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["mug_000.json", "mug_000.obj", "mug_001.json",
                                                                   "mug_001.obj"]
    extended = generate_library("mug", 1, 5, tmp_path / "a", start_index=2)
    assert extended[0].name == "mug_002.obj"


@pytest.mark.parametrize("style", ["units", "unit_box"])
def test_sidecar_round_trip(tmp_path: Path, style: str) -> None:
    gen = generate("knife", 4)
    path = write_generated(gen, tmp_path / "knife_x.obj", np.random.default_rng(9), style=style)
    raw = load_mesh(path)
    sidecar = read_sidecar_for(path)
    assert sidecar is not None and sidecar.category == "knife"
    assert sidecar.generator["family"] == "knife" and sidecar.generator["seed"] == 4
    assert sidecar.generator["raw_style"] == style
    assert sidecar.generator["params"] == gen.params
    assert is_similarity(sidecar.raw_to_canonical)
    for name, point in sidecar.keypoints_in_canonical().items():
        assert np.allclose(point, gen.keypoints[name], atol=1e-6)
    back = transform_points(sidecar.raw_to_canonical, raw.vertices)
    assert np.allclose(back.min(axis=0), gen.mesh.bounds[0], atol=1e-5)
    assert np.allclose(back.max(axis=0), gen.mesh.bounds[1], atol=1e-5)
    assert raw.is_watertight
    if style == "unit_box":
        assert np.all(np.abs(raw.vertices) <= 1.0 + 1e-6) and np.isclose(raw.extents.max(), 2.0, atol=1e-5)
    else:
        assert sidecar.generator["raw_unit"] in UNITS
    regenerated = generate_from_params("knife", sidecar.generator["params"], seed=4)
    assert np.array_equal(regenerated.mesh.vertices, gen.mesh.vertices)


def test_random_raw_transform_is_a_similarity_with_a_known_unit() -> None:
    rng = np.random.default_rng(0)
    scales = set()
    for _ in range(40):
        matrix = random_raw_transform(rng)
        assert is_similarity(matrix)
        scale = abs(np.linalg.det(matrix[:3, :3])) ** (1 / 3)
        scales.add(min(UNITS.values(), key=lambda u: abs(u - scale)))
        assert np.isclose(min(abs(u - scale) for u in UNITS.values()), 0.0, atol=1e-9)
    assert len(scales) >= 4
    with pytest.raises(AffordGenError):
        random_raw_transform(rng, style="unit_box")


def test_write_generated_other_formats_and_canonical(tmp_path: Path) -> None:
    gen = generate("cup", 1)
    ply = write_generated(gen, tmp_path / "cup.ply", raw_pose=False)
    assert np.allclose(load_mesh(ply).bounds, gen.mesh.bounds, atol=1e-6)
    assert np.allclose(read_sidecar_for(ply).raw_to_canonical, np.eye(4))
    with pytest.raises(AffordGenError, match="cannot write"):
        write_generated(gen, tmp_path / "other.xyz")
    assert not (tmp_path / "other.json").exists() and not (tmp_path / "other.xyz").exists()


def test_cli_writes_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lib"
    code = cli_main(["meshes", "generate", "--category", "shoe", "--count", "2", "--seed", "1", "--out", str(out),
                     "--json"])
    assert code == 0
    listing = json.loads(capsys.readouterr().out)
    assert [Path(p).name for p in listing["meshes"]] == ["shoe_000.obj", "shoe_001.obj"]
    sides = [read_sidecar_for(Path(p)).generator["params"]["side"] for p in listing["meshes"]]
    assert sides == ["left", "right"]
    code = cli_main(["meshes", "generate", "--category", "mug", "--count", "1", "--seed", "1", "--out", str(out),
                     "--style", "unit_box", "--start-index", "4"])
    assert code == 0 and capsys.readouterr().out.strip().endswith("mug_004.obj")
    assert cli_main(["meshes", "generate", "--category", "mug", "--count", "1", "--seed", "-3", "--out",
                     str(out)]) == 2
    assert "non-negative" in capsys.readouterr().err


def test_bundled_sample_library_is_complete() -> None:
    root = Path(__file__).resolve().parents[1] / "data" / "meshes"
    if not root.exists():
        pytest.skip("bundled sample library not generated")
    for category in CATEGORIES:
        files = sorted((root / category).glob("*.obj"))
        assert len(files) == (5 if category in MANIPULATED_CATEGORIES else 2), category
        assert files[0].stem == f"{category}_000"
        assert all(f.with_suffix(".json").exists() for f in files)
    sides = [read_sidecar_for(root / "shoe" / f"shoe_00{i}.obj").generator["params"]["side"] for i in (0, 1)]
    assert sides == ["left", "right"]
