"""``<task>/evaluation`` in the Definitions, its mesh groups, and a policy-less partition failing in one line."""

from __future__ import annotations

from pathlib import Path

import dagster as dg

from affordgen_ops.conventions import TASKS, mesh_partition_key, mesh_split, source_keys
from assets.evaluation import EvaluationConfig, build_evaluation, evaluation_asset_key, evaluation_meshes
from assets.partitions import dataset_partitions
from assets.resources import MeshLibrary, StorageRoot

REPO = Path(__file__).resolve().parent.parent


def test_every_task_has_an_evaluation_asset_reading_its_policy():
    from pipelines.definitions import build_definitions

    defs = build_definitions()
    graph = defs.resolve_asset_graph()
    for task in TASKS.values():
        key = evaluation_asset_key(task)
        node = graph.get(key)
        assert node.partitions_def == dataset_partitions
        assert dg.AssetKey([task.key_prefix, "policy"]) in node.parent_keys


def test_mesh_groups_follow_the_split_and_keep_the_source_apart():
    task = TASKS["mug-hang"]
    groups = evaluation_meshes(task, REPO / "data" / "meshes", seen=10, unseen=10)
    assert [p.stem for p in groups["source"]] == [task.source_mesh_key]
    for group in ("seen", "unseen"):
        for path in groups[group]:
            key = mesh_partition_key(path.name)
            assert mesh_split(key) == group and key not in source_keys("mug")
    assert "source" not in evaluation_meshes(TASKS["mug-pour"], REPO / "data" / "meshes", 1, 1)


def test_a_recipe_without_a_trained_policy_fails_in_one_line(tmp_path: Path):
    task = TASKS["knife-cut"]
    result = dg.materialize(
        [build_evaluation(task)], partition_key="affordgen_4x5", instance=dg.DagsterInstance.ephemeral(),
        resources={"mesh_library": MeshLibrary(root=str(REPO / "data" / "meshes")),
                   "storage": StorageRoot(root=str(tmp_path))},
        run_config=dg.RunConfig({f"{task.key_prefix}__evaluation": EvaluationConfig(poses=1)}),
        raise_on_error=False,
    )
    assert not result.success
    failure = next(e for e in result.all_events if e.event_type_value == "STEP_FAILURE")
    message = failure.event_specific_data.error.message
    assert "no checkpoint folder here" in message
    assert not (tmp_path / "evaluation").exists()
