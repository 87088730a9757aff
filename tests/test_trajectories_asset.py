"""``<task>/trajectories`` on a real Dagster instance (SQLite under a temporary DAGSTER_HOME), real simulator.

One test walks what a user does: run the pipeline (canonical meshes, the knife-cut source without a
demonstration, keypoint correspondences), see generation refuse with one line saying how to record a
source demonstration, record one with the expert (``trajectories.source.record_source_demo``, as
``affordgen generate`` does; ``source_demos`` with ``episodes >= 1`` records the same plus point clouds,
minutes more on software Vulkan), materialise one mesh's partition
at one pose, and check its parquet and metadata; materialising it again with the same seed gives the
same trajectories, and a partition whose correspondence is missing fails alone, naming the file.
"""

import json
import os
from pathlib import Path

import dagster as dg
import numpy as np
import pyarrow.parquet as pq
import pytest

from affordgen_ops.trajectories.source import record_source_demo
from affordgen_ops.trajectories.store import read_episodes, read_metadata
from pipelines.commands import _failure_line, run_pipeline
from pipelines.definitions import build_definitions

KEY = dg.AssetKey(["knife_cut", "trajectories"])
OP = "knife_cut__trajectories"
TARGET = "knife_000"


@pytest.fixture
def project(make_project) -> Path:
    """A library of two generated knives (seed 0 under the task's designated source key, and knife_000, the
    target), a storage root and a DAGSTER_HOME, all temporary."""
    return make_project("knife", 2, deployment="ci")


def _generate(defs: dg.Definitions, instance: dg.DagsterInstance, partition: str, poses: int = 1,
              seed: int = 0) -> dg.ExecuteInProcessResult:
    return defs.resolve_job_def("knife_trajectories_job").execute_in_process(
        partition_key=partition, instance=instance, raise_on_error=False,
        run_config={"ops": {OP: {"config": {"poses": poses, "seed": seed}}}},
    )


@pytest.mark.sim
@pytest.mark.slow
def test_trajectories_asset_materialises_one_mesh(project: Path) -> None:
    source = run_pipeline([], tasks=["knife-cut"], progress=False)  # the default: no source demonstration
    assert source.succeeded == ["source_demos/knife-cut"], source
    defs = build_definitions()
    instance = dg.DagsterInstance.get()
    instance.add_dynamic_partitions("meshes_knife", [TARGET])
    meshes = defs.resolve_job_def("knife_meshes_job").execute_in_process(  # canonical mesh, correspondence
        partition_key=TARGET, instance=instance, raise_on_error=False)
    assert meshes.success, _failure_line(meshes)
    storage = Path(os.environ["AFFORDGEN_STORAGE_ROOT"])
    out_dir = storage / "trajectories" / "knife_cut" / TARGET

    refused = _generate(defs, instance, TARGET)
    assert not refused.success
    line = _failure_line(refused)
    assert "\n" not in line and "no successful source demonstration of knife-cut" in line
    assert "--source-episodes" in line and not out_dir.exists()

    # one expert demonstration, without the point clouds that source_demos(episodes>=1) also renders
    # (minutes on software Vulkan; generation does not read them)
    record_source_demo("knife-cut", storage / "source_demos" / "knife-cut", seed=0, episodes=1)

    result = _generate(defs, instance, TARGET)
    assert result.success, _failure_line(result)
    parquet = out_dir / "trajectories.parquet"
    assert {p.name for p in out_dir.iterdir()} == {"trajectories.parquet", "outcomes.png"}
    table = pq.read_table(parquet).to_pandas()
    episodes = read_episodes(parquet)
    assert [e["episode"] for e in episodes] == [0]
    assert set(table.mesh) == {TARGET} and set(table.task) == {"knife-cut"} and set(table.seed) == {0}
    for episode, rows in table.groupby("episode"):
        assert list(rows.step) == list(range(len(rows)))
        assert rows.success.iloc[0] == episodes[episode]["success"]
        assert rows.qpos.notna().all()  # the simulator's observed states are recorded
    assert read_metadata(parquet)["seed"] == 0

    record = instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=KEY, asset_partitions=[TARGET]), limit=1).records[0]
    meta = record.asset_materialization.metadata
    successes = sum(bool(e["success"]) for e in episodes)
    assert meta["attempts"].value == 1 and meta["successes"].value == successes
    assert meta["yield"].value == pytest.approx(successes / 1)
    failures = meta["failures_by_reason"].value
    assert set(failures) == {"ik", "planning", "task"} and successes + sum(failures.values()) == 1
    assert meta["seconds"].value > 0 and "simulation_s" in meta["timings_s"].value
    assert meta["outcomes"].value.startswith("![knife-cut/knife_000](data:image/png;base64,")
    assert meta["content_hash"].value
    assert successes >= 1, json.dumps(episodes)

    # the same seed gives the same trajectories: the plans and what the physics did
    first = table
    again = _generate(defs, instance, TARGET)
    assert again.success, _failure_line(again)
    second = pq.read_table(parquet).to_pandas()
    assert len(second) == len(first)
    for column in ("planned_qpos", "action", "qpos", "object_pose"):
        assert np.allclose(np.stack(first[column]), np.stack(second[column]), atol=1e-6), column

    # a partition without its inputs fails alone, in one line naming the missing file
    instance.add_dynamic_partitions("meshes_knife", ["knife_999"])
    missing = _generate(defs, instance, "knife_999")
    assert not missing.success
    line = _failure_line(missing)
    assert "\n" not in line and "knife_999" in line
    assert not (storage / "trajectories" / "knife_cut" / "knife_999").exists()
    assert parquet.exists()


def test_a_numerical_exception_of_the_planner_fails_its_attempt_only() -> None:
    """mplib or TOPP-RA breaking down numerically on one pose is that attempt's failure, with its reason
    (``generate`` records a ``PlanError`` per episode and goes on), not an exception out of the mesh."""
    from affordgen_ops.trajectories.plan import PLANNING, PlanError, numerical_failure_is

    with pytest.raises(PlanError) as caught, numerical_failure_is(PLANNING, "TOPP-RA time parameterisation"):
        np.linalg.inv(np.zeros((3, 3)))  # singular: LinAlgError, as from a degenerate path
    assert caught.value.reason == "planning"
    assert "TOPP-RA time parameterisation failed numerically (LinAlgError: Singular matrix)" in caught.value.detail
    with pytest.raises(PlanError, match="no IK"), numerical_failure_is(PLANNING, "x"):
        raise PlanError("ik", "no IK")  # the planner's own verdicts pass through unchanged
    with pytest.raises(KeyError), numerical_failure_is(PLANNING, "x"):
        raise KeyError("a bug stays a bug")
