"""``<task>/policy`` on a real Dagster instance (SQLite in a temporary folder), reading a real zarr store.

The store is the synthetic one (``affordgen_ops.policy.synthetic``) written where ``<task>/dataset`` puts
its store, so the asset runs exactly as after ``affordgen dataset export``, without the simulator.
"""

from __future__ import annotations

import base64
import json

import dagster as dg
import numpy as np
import pytest

from affordgen_ops.conventions import TASKS, stage_dir
from affordgen_ops.policy.inference import Policy
from affordgen_ops.policy.synthetic import make_episodes, write_store, write_synthetic_store
from assets.partitions import dataset_partitions
from assets.policy import build_policy
from assets.resources import StorageRoot

TASK = TASKS["mug-hang"]
OP = "mug_hang__policy"
RUN_CONFIG = {"ops": {OP: {"config": {"steps": 4, "batch_size": 8, "device": "cpu", "checkpoint_every": 2}}}}


@pytest.fixture
def instance(tmp_path):
    home = tmp_path / "dagster_home"
    home.mkdir()
    with dg.instance_for_test(temp_dir=str(home)) as instance:
        yield instance


def _materialise(instance, root, partition):
    return dg.materialize([build_policy(TASK)], partition_key=partition, instance=instance,
                          resources={"storage": StorageRoot(root=str(root))}, run_config=RUN_CONFIG,
                          raise_on_error=False)


def test_policy_asset_trains_one_recipe_and_a_bad_store_fails_alone(instance, tmp_path):
    asset = build_policy(TASK)
    assert asset.partitions_def == dataset_partitions
    assert asset.asset_deps[asset.key] == {dg.AssetKey(["mug_hang", "dataset"])}
    root = tmp_path / "storage"
    store = stage_dir(root, "dataset", "mug_hang", "affordgen_4x5") / "dataset.zarr"
    write_synthetic_store(store, n_episodes=4, seed=0, steps=20, num_points=64, task="mug-hang")

    result = _materialise(instance, root, "affordgen_4x5")
    assert result.success
    target = stage_dir(root, "policy", "mug_hang", "affordgen_4x5")
    assert sorted(p.name for p in target.iterdir()) == [
        "config.json", "loss_curve.png", "normalizer.json", "policy.safetensors", "training.json"]
    policy = Policy.load(target)
    assert policy.config.task == "mug-hang" and policy.config.down_dims == (64, 128, 256)
    event = instance.get_latest_materialization_event(asset.key)
    metadata = event.asset_materialization.metadata
    assert metadata["steps"].value == 4 and metadata["final_loss"].value > 0
    assert metadata["path"].value == str(target)
    picture = metadata["loss_curve"].value
    assert picture.startswith("![") and base64.b64decode(picture.split("base64,")[1].rstrip(")"))[:4] == b"\x89PNG"
    assert not (root / "policy_checkpoints" / "mug_hang" / "affordgen_4x5").exists() or not any(
        (root / "policy_checkpoints" / "mug_hang" / "affordgen_4x5").iterdir())
    trained = (target / "policy.safetensors").read_bytes()

    # a broken store fails its own partition in one line and leaves the trained policy as it was
    cloud, state, action, ends = make_episodes(2, seed=0, steps=10, num_points=64)
    action[3, 0] = np.nan
    write_store(store, cloud, state, action, ends, {"task": "mug-hang"})
    failed = _materialise(instance, root, "affordgen_4x5")
    assert not failed.success
    failure = next(e for e in failed.all_events if e.event_type_value == "STEP_FAILURE")
    description = failure.step_failure_data.user_failure_data.description
    assert "\n" not in description and "data/action has 1 NaN/inf values" in description and str(store) in description
    assert (target / "policy.safetensors").read_bytes() == trained
    assert json.loads((target / "config.json").read_text())["task"] == "mug-hang"

    missing = _materialise(instance, root, "affordgen_20x50")  # no store for this recipe
    assert not missing.success and not stage_dir(root, "policy", "mug_hang", "affordgen_20x50").exists()
