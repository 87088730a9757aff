"""The DemoGen-style and CPGen-style baselines' data, with the real simulator and the bundled meshes.

The stretch (``baselines.stretch``) is checked against the canonical boxes of the bundled knives: its
factors repeat with the seed, a copy does not depend on how many there are, and the copies' boxes reach
from the smallest knife's box to the largest on every axis. A stretched copy of the knife-cut source
(``baselines.meshes``) has every vertex and every keypoint where the stretch carries the source's, stays
watertight, and gets its hulls by the same map (cached, no CoACD run); a CPGen-style run on stretched
copies succeeds in the simulator. Last, ``<task>/baseline_trajectories`` on a real Dagster instance (SQLite
under a temporary DAGSTER_HOME): refused in one line without a source demonstration, then both methods.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import dagster as dg
import numpy as np
import pytest
import trimesh

from affordgen_ops.baselines.meshes import read_baseline_mesh, rest_matrix, rested_extents, write_baseline_mesh
from affordgen_ops.baselines.plans import category_boxes, make_plan
from affordgen_ops.baselines.stretch import draw_factors, stretch_matrix, stretch_range
from affordgen_ops.conventions import BASELINE_SEED_OFFSETS, EVALUATION_SEED_OFFSET, baseline_seed
from affordgen_ops.errors import AffordGenError
from affordgen_ops.trajectories.source import record_source_demo
from affordgen_ops.trajectories.store import read_metadata
from pipelines.commands import _failure_line, run_pipeline
from pipelines.definitions import build_definitions

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def knife_boxes(tmp_path_factory) -> dict[str, tuple[float, float, float]]:
    """The canonical boxes of the bundled knives (canonicalised into a temporary store)."""
    from affordgen_ops.canonical_store import canonicalise_entry
    from affordgen_ops.meshes.catalog import list_meshes

    root = tmp_path_factory.mktemp("canonical") / "knife"
    for entry in list_meshes(REPO / "data" / "meshes", "knife"):
        canonicalise_entry(entry, root / entry.key)
    return category_boxes(root)


@pytest.fixture(scope="module")
def knife_source(recorded_source) -> Path:
    return recorded_source("knife-cut")


def test_baseline_seeds_are_disjoint_from_affordgens_and_evaluations():
    assert baseline_seed("demogen", 0) == BASELINE_SEED_OFFSETS["demogen"] == 1 << 38
    assert baseline_seed("cpgen", 0) == 1 << 39 and baseline_seed("cpgen", (1 << 38) - 1) < EVALUATION_SEED_OFFSET
    assert baseline_seed("demogen", (1 << 38) - 1) < baseline_seed("cpgen", 0)
    with pytest.raises(ValueError, match="baseline seed"):
        baseline_seed("cpgen", 1 << 38)
    with pytest.raises(AffordGenError, match="at least 1"):
        make_plan("demogen", "knife-cut", "knife_004", 0, 0)
    with pytest.raises(AffordGenError, match="unknown baseline method"):
        make_plan("mimicgen", "knife-cut", "knife_004", 3, 0)


def test_the_stretch_spans_the_categorys_boxes_and_repeats_with_the_seed(knife_boxes):
    assert len(knife_boxes) == 5
    source = np.asarray(knife_boxes["knife_004"])
    refs = np.asarray(list(knife_boxes.values()))
    bounds = stretch_range(source, refs)
    assert np.allclose(source * bounds.low, refs.min(axis=0)) and np.allclose(source * bounds.high, refs.max(axis=0))

    plan = make_plan("cpgen", "knife-cut", "knife_004", 300, 0, source, knife_boxes)
    factors = np.array([m.factors for m in plan.meshes])
    assert plan.run_seed == baseline_seed("cpgen", 0) and [m.poses for m in plan.meshes] == [1] * 300
    assert np.all(factors >= np.asarray(bounds.low) - 1e-12) and np.all(factors <= np.asarray(bounds.high) + 1e-12)
    extents = factors * source  # the copies' boxes
    span = refs.max(axis=0) - refs.min(axis=0)
    assert np.all(extents.min(axis=0) <= refs.min(axis=0) + 0.03 * span)  # from the smallest knife's box...
    assert np.all(extents.max(axis=0) >= refs.max(axis=0) - 0.03 * span)  # ...to the largest, on every axis
    assert len({m.name for m in plan.meshes}) == 300

    again = make_plan("cpgen", "knife-cut", "knife_004", 5, 0, source, knife_boxes)
    assert [m.factors for m in again.meshes] == [m.factors for m in plan.meshes[:5]]  # copy i: whatever the count
    other = make_plan("cpgen", "knife-cut", "knife_004", 5, 1, source, knife_boxes)
    assert not np.allclose([m.factors for m in other.meshes], factors[:5])
    assert np.allclose(draw_factors(bounds, 7, 3), draw_factors(bounds, 7, 3))
    with pytest.raises(AffordGenError, match="no canonical meshes"):
        make_plan("cpgen", "knife-cut", "knife_004", 5, 0, source, {})


def _affine_weights(points: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Weights w (summing to one) with sum w_i points_i = target, for four points spanning space."""
    a = np.vstack([points.T, np.ones(len(points))])
    return np.linalg.solve(a, np.append(target, 1.0))


def test_a_stretched_copy_carries_its_keypoints_with_its_surface(knife_source, knife_boxes, tmp_path):
    from affordgen_ops.sidecar import read_sidecar_for
    from affordgen_ops.sim.convex import CACHE_SUFFIX, convex_parts
    from affordgen_ops.task_source import read_task_source

    source = read_task_source(knife_source)
    assert np.allclose(rest_matrix(source), np.eye(4), atol=1e-9)  # an in-category source is canonical already
    factors = (1.3, 0.7, 1.6)
    transform = stretch_matrix(factors) @ rest_matrix(source)
    copy = write_baseline_mesh(source, transform, tmp_path / "a", "knife_004_stretch_test", {"method": "cpgen"})

    original = source.canonical.load_mesh()
    stretched = trimesh.load(copy.mesh_path, force="mesh", process=False)
    assert stretched.vertices.shape == original.vertices.shape
    assert np.allclose(stretched.vertices, original.vertices * factors, atol=1e-6)
    assert np.allclose(copy.extents_m, rested_extents(source) * factors, atol=1e-5)
    assert copy.watertight == original.is_watertight and copy.watertight

    # each keypoint is where the stretch carries it relative to the surface: as an affine combination of the
    # nearest source vertices, the same combination of the copy's vertices
    for name, point in source.canonical.keypoints.items():
        near = np.argsort(np.linalg.norm(original.vertices - point, axis=1))
        chosen = [near[0]]
        for i in near[1:]:  # four nearby vertices that span space
            trial = chosen + [int(i)]
            offsets = original.vertices[trial[1:]] - original.vertices[trial[0]]
            if np.linalg.matrix_rank(offsets, tol=1e-6) == len(trial) - 1:
                chosen = trial
            if len(chosen) == 4:
                break
        w = _affine_weights(original.vertices[chosen], point)
        assert np.allclose(copy.keypoints[name], w @ stretched.vertices[chosen], atol=1e-5), name
        assert np.allclose(copy.keypoints[name], point * factors, atol=1e-9), name

    sidecar = read_sidecar_for(copy.mesh_path)
    assert sidecar.category == "knife" and set(sidecar.keypoints) == set(source.canonical.keypoints)
    assert sidecar.generator["source_key"] == "knife_004" and sidecar.generator["method"] == "cpgen"
    # its hulls: the source's, stretched, in the simulator's cache (convex_parts reads them, no CoACD)
    cache = copy.mesh_path.with_name(copy.mesh_path.name + CACHE_SUFFIX)
    before = cache.read_bytes()
    path, hulls = convex_parts(copy.mesh_path)
    assert path == cache and cache.read_bytes() == before
    source_hulls = convex_parts(source.canonical.mesh_path)[1]
    assert len(hulls) == len(source_hulls)
    assert np.allclose(np.vstack([h.bounds for h in hulls]).min(axis=0), np.vstack(
        [h.bounds for h in source_hulls]).min(axis=0) * factors, atol=1e-5)

    # the same inputs give the same bytes; a folder that already holds them is kept
    twin = write_baseline_mesh(source, transform, tmp_path / "b", "knife_004_stretch_test", {"method": "cpgen"})
    assert twin.mesh_path.read_bytes() == copy.mesh_path.read_bytes() and twin.content_hash == copy.content_hash
    stamp = copy.mesh_path.stat().st_mtime_ns
    write_baseline_mesh(source, transform, tmp_path / "a", "knife_004_stretch_test", {"method": "cpgen"})
    assert copy.mesh_path.stat().st_mtime_ns == stamp
    assert read_baseline_mesh(tmp_path / "a").keypoints.keys() == copy.keypoints.keys()


@pytest.mark.sim
@pytest.mark.slow
def test_cpgen_trajectories_on_stretched_knives_succeed_in_the_simulator(knife_source, knife_boxes, tmp_path):
    from affordgen_ops.baselines.generate import generate_baseline, read_baseline_record
    from affordgen_ops.trajectories.store import read_episodes, read_metadata

    summary = generate_baseline("cpgen", knife_source, tmp_path / "meshes", tmp_path / "out", 2, 0, knife_boxes)
    record = read_baseline_record(tmp_path / "out")
    assert record["plan"]["method"] == "cpgen" and record["attempts"] == 2 and not summary.failed_meshes
    assert record["plan"]["reference_meshes"] == sorted(knife_boxes)
    assert summary.successes >= 1, json.dumps(record["meshes"])
    for row in record["meshes"]:
        meta = read_metadata(tmp_path / "out" / row["parquet"])
        assert meta["mesh"] == row["name"] and meta["seed"] == baseline_seed("cpgen", 0)
        assert Path(meta["mesh_file"]) == tmp_path / "meshes" / row["name"] / "mesh.obj"
        mesh = read_baseline_mesh(tmp_path / "meshes" / row["name"])
        assert np.allclose(meta["keypoints"]["blade_edge_mid"], mesh.keypoints["blade_edge_mid"])
        assert [e["success"] for e in read_episodes(tmp_path / "out" / row["parquet"])] == [row["successes"] == 1]


def _refs(episodes_by_mesh: dict[str, list[bool]]):
    from affordgen_ops.episodes.dataset import EpisodeRef

    return [EpisodeRef(Path("/episodes") / mesh, "knife-cut", mesh, {"episode": i, "success": ok, "file": f"{i}.mcap"})
            for mesh, outcomes in episodes_by_mesh.items() for i, ok in enumerate(outcomes)]


def test_baseline_recipes_take_the_same_budget_through_their_own_selectors():
    from affordgen_ops.conventions import DATASET_RECIPES, DatasetRecipe
    from affordgen_ops.episodes.dataset import select_for_recipe

    budgets = {r.demonstrations for r in DATASET_RECIPES.values() if r.method == "affordgen"}
    for n in budgets:  # every AffordGen budget has both baselines at the same number of demonstrations
        assert DATASET_RECIPES[f"demogen_1x{n}"].demonstrations == n == DATASET_RECIPES[f"cpgen_{n}x1"].demonstrations

    demogen = _refs({"knife_004": [True, False, True, True]})
    chosen = select_for_recipe(demogen, DatasetRecipe("demogen", 1, 3), seed=0)
    assert sorted(r.record["episode"] for r in chosen) == [0, 2, 3]  # the successful ones only
    with pytest.raises(AffordGenError, match=r"needs 1 mesh.*4 successful"):
        select_for_recipe(demogen, DatasetRecipe("demogen", 1, 4))
    with pytest.raises(AffordGenError, match="source mesh alone"):
        select_for_recipe(demogen, DatasetRecipe("demogen", 2, 1))

    cpgen = _refs({f"knife_004_stretch_{i:04d}": [i % 3 != 0] for i in range(9)})  # 0, 3, 6 failed
    first = select_for_recipe(cpgen, DatasetRecipe("cpgen", 5, 1), seed=0)
    assert len({r.mesh for r in first}) == 5 and all(r.record["success"] for r in first)
    assert [r.mesh for r in select_for_recipe(cpgen, DatasetRecipe("cpgen", 5, 1), seed=0)] == [r.mesh for r in first]
    assert {r.mesh for r in select_for_recipe(cpgen, DatasetRecipe("cpgen", 6, 1), seed=1)} == {
        r.mesh for r in cpgen if r.record["success"]}
    with pytest.raises(AffordGenError, match="needs 7 mesh"):
        select_for_recipe(cpgen, DatasetRecipe("cpgen", 7, 1))


def test_the_baseline_assets_sit_in_the_graph_per_method():
    import dagster as dg

    from pipelines.definitions import build_definitions

    graph = build_definitions().resolve_asset_graph()
    for prefix in ("knife_cut", "mug_hang", "mug_pour"):
        trajectories = graph.get(dg.AssetKey([prefix, "baseline_trajectories"]))
        assert trajectories.partitions_def.get_partition_keys() == ["demogen", "cpgen"]
        episodes = graph.get(dg.AssetKey([prefix, "baseline_episodes"]))
        assert dg.AssetKey([prefix, "baseline_trajectories"]) in episodes.parent_keys
        assert dg.AssetKey([prefix, "baseline_episodes"]) in graph.get(dg.AssetKey([prefix, "dataset"])).parent_keys


def test_a_cross_category_copy_turns_its_points_with_its_mesh(tmp_path):
    """handbag-hang replays a mug: the mug's side handle becomes the bag's top handle (a quarter turn about y),
    the turned mug rests on z = 0 again, and its grip and hole turn with it (the grip above the hole)."""
    from affordgen_ops.baselines.meshes import mapped_source
    from affordgen_ops.conventions import TASKS
    from affordgen_ops.task_source import prepare_task_source, source_entry

    spec = TASKS["handbag-hang"]
    source = prepare_task_source(spec, source_entry(spec, REPO / "data" / "meshes"), tmp_path / "source")
    factors = np.array([1.2, 0.9, 1.1])
    mesh, points = mapped_source(source, stretch_matrix(factors) @ rest_matrix(source))
    lo, hi = mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-9) and np.allclose((lo + hi)[:2], 0.0, atol=1e-9)
    assert set(points) == {"handle_grip", "handle_hole"}
    turned = source.load_mesh()  # the mug as correspondence sees it, turned into the handbag's frame
    shift = -np.array([(turned.bounds[0][0] + turned.bounds[1][0]) / 2, (turned.bounds[0][1] + turned.bounds[1][1]) / 2,
                       turned.bounds[0][2]])
    for name, point in source.keypoints_for_target().items():
        assert np.allclose(points[name], (point + shift) * factors, atol=1e-9), name
    assert points["handle_grip"][2] > points["handle_hole"][2] > 0.5 * hi[2]  # the handle on top


KEY = dg.AssetKey(["knife_cut", "baseline_trajectories"])
KNIVES = ["knife_004", "knife_000"]  # the designated source and one other


def _materialise(defs: dg.Definitions, instance: dg.DagsterInstance, key: dg.AssetKey, partition: str,
                 config: dict | None = None) -> dg.ExecuteInProcessResult:
    op = "__".join(key.path)
    return dg.materialize([defs.get_assets_def(key)], partition_key=partition, instance=instance,
                          resources=defs.resources, raise_on_error=False,
                          run_config={"ops": {op: {"config": config}}} if config else None)


@pytest.mark.sim
@pytest.mark.slow
def test_baseline_trajectories_materialise_per_method(make_project) -> None:
    make_project("knife", 2, deployment="ci")
    source = run_pipeline([], tasks=["knife-cut"], progress=False)  # the source, without a demonstration
    assert source.succeeded == ["source_demos/knife-cut"], source
    defs = build_definitions()
    instance = dg.DagsterInstance.get()
    instance.add_dynamic_partitions("meshes_knife", KNIVES)
    for key in KNIVES:  # the boxes CPGen's stretch spans
        result = _materialise(defs, instance, dg.AssetKey(["knife", "canonical_meshes"]), key)
        assert result.success, _failure_line(result)
    storage = Path(os.environ["AFFORDGEN_STORAGE_ROOT"])
    out = storage / "baseline_trajectories" / "knife_cut"

    refused = _materialise(defs, instance, KEY, "cpgen", {"demos": 1})
    assert not refused.success
    line = _failure_line(refused)
    assert "\n" not in line and "no successful source demonstration of knife-cut" in line
    assert not (out / "cpgen").exists()

    record_source_demo("knife-cut", storage / "source_demos" / "knife-cut", seed=0, episodes=1)

    demogen = _materialise(defs, instance, KEY, "demogen", {"demos": 1, "seed": 3})
    assert demogen.success, _failure_line(demogen)
    parquet = out / "demogen" / "knife_004" / "trajectories.parquet"
    meta = read_metadata(parquet)
    assert meta["mesh"] == "knife_004" and meta["seed"] == baseline_seed("demogen", 3) and meta["poses"] == 1
    assert Path(meta["mesh_file"]).is_relative_to(storage / "baseline_meshes" / "knife_cut" / "demogen" / "seed_3")
    source_record = json.loads((storage / "source_demos" / "knife-cut" / "source_mesh" / "canonical.json").read_text())
    for name in ("handle_center", "blade_edge_mid"):  # the source's own points, not transferred ones
        assert meta["keypoints"][name] == pytest.approx(source_record["keypoints"][name], abs=1e-9)

    cpgen = _materialise(defs, instance, KEY, "cpgen", {"demos": 2})
    assert cpgen.success, _failure_line(cpgen)
    record = json.loads((out / "cpgen" / "baseline.json").read_text())
    assert record["plan"]["reference_meshes"] == sorted(KNIVES) and record["attempts"] == 2
    names = [m["name"] for m in record["meshes"]]
    assert names == ["knife_004_stretch_0000", "knife_004_stretch_0001"]
    for name in names:
        mesh_dir = storage / "baseline_meshes" / "knife_cut" / "cpgen" / "seed_0" / name
        assert {p.name for p in mesh_dir.iterdir()} == {"mesh.obj", "mesh.json", "canonical.json",
                                                          "mesh.obj.coacd.ply"}
        assert read_metadata(out / "cpgen" / name / "trajectories.parquet")["mesh_file"] == str(mesh_dir / "mesh.obj")

    meta = instance.fetch_materializations(dg.AssetRecordsFilter(asset_key=KEY, asset_partitions=["cpgen"]),
                                           limit=1).records[0].asset_materialization.metadata
    assert meta["attempts"].value == 2 and meta["successes"].value == record["successes"]
    assert meta["run_seed"].value == baseline_seed("cpgen", 0) and meta["reference_meshes"].value == sorted(KNIVES)
    assert meta["picture"].value.startswith("![knife-cut/cpgen](data:image/png;base64,")
    low, high = meta["stretch_range"].value["low"], meta["stretch_range"].value["high"]
    assert all(lo <= hi for lo, hi in zip(low, high, strict=True))
