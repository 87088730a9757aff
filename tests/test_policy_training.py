"""Training on real stores and checkpoints on disk: the loss falls, one episode is reproduced, the same
seed gives the same weights, a stopped run resumes where it stopped, and bad checkpoints are one line."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from affordgen_ops.policy import checkpoint as ckpt
from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.dataset import load_store
from affordgen_ops.policy.errors import CheckpointError, PolicyConfigError
from affordgen_ops.policy.inference import Policy
from affordgen_ops.policy.offline_eval import evaluate_offline
from affordgen_ops.policy.synthetic import write_synthetic_store
from affordgen_ops.policy.train import train_policy


def tiny(**overrides) -> PolicyConfig:
    """A small model and batch: these tests check the trainer's mechanics, not what it learns."""
    values = {"down_dims": (16, 32, 64), "batch_size": 8, "steps": 12, "checkpoint_every": 4, "device": "cpu",
              **overrides}
    return PolicyConfig.from_preset("cpu", **values)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_store(tmp_path_factory.mktemp("policy") / "train.zarr", n_episodes=6, seed=0, steps=20,
                                 num_points=64)


def weights(folder) -> dict[str, torch.Tensor]:
    return load_file(str(folder / ckpt.WEIGHTS_FILE))


def same_weights(a, b) -> bool:
    wa, wb = weights(a), weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_policy_folder_holds_ema_and_raw_weights_config_and_normaliser(store, tmp_path):
    result = train_policy(store, tiny(), tmp_path / "p")
    names = sorted(p.name for p in (tmp_path / "p").iterdir())
    assert names == ["config.json", "normalizer.json", "policy.safetensors", "training.json"]  # checkpoints gone
    tensors = weights(tmp_path / "p")
    assert any(k.startswith("ema.") for k in tensors) and any(k.startswith("model.") for k in tensors)
    config = json.loads((tmp_path / "p" / "config.json").read_text())
    assert (config["state_dim"], config["action_dim"], config["num_points"], config["task"]) == (
        9, 8, 64, "synthetic-reach")
    training = json.loads((tmp_path / "p" / "training.json").read_text())
    assert training["steps"] == result.steps == 12 and len(training["losses"]) == 12
    assert training["final_loss"] == pytest.approx(np.mean(training["losses"]))


def test_same_store_config_and_seed_give_identical_weights(store, tmp_path):
    train_policy(store, tiny(seed=3), tmp_path / "a")
    train_policy(store, tiny(seed=3), tmp_path / "b")
    train_policy(store, tiny(seed=4), tmp_path / "c")
    assert same_weights(tmp_path / "a", tmp_path / "b")
    assert not same_weights(tmp_path / "a", tmp_path / "c")


class StopRunError(Exception):
    """Raised from the progress callback: the run dies at that step as a killed process would."""


def test_a_stopped_run_resumes_from_its_last_checkpoint_and_ends_as_an_unstopped_one(store, tmp_path):
    train_policy(store, tiny(), tmp_path / "whole")

    def stop_at_6(report):
        if report.step == 6:
            raise StopRunError

    with pytest.raises(StopRunError):
        train_policy(store, tiny(), tmp_path / "run", progress=stop_at_6)
    checkpoints = tmp_path / "run" / "checkpoints"
    assert [p.name for p in checkpoints.iterdir()] == ["step_00000004"]  # complete, nothing half-written
    assert not (tmp_path / "run" / ckpt.WEIGHTS_FILE).exists()
    (checkpoints / ".step_00000008.x.tmp").mkdir()  # what a kill during a write leaves: ignored, removed
    seen = []
    result = train_policy(store, tiny(), tmp_path / "run", progress=lambda r: seen.append(r.step))
    assert result.resumed_from == 4 and seen[0] == 5 and len(result.losses) == 12
    assert not checkpoints.exists()
    assert same_weights(tmp_path / "whole", tmp_path / "run")


def test_checkpoint_of_another_config_is_refused_and_kept(store, tmp_path):
    def stop_at_5(report):
        if report.step == 5:
            raise StopRunError

    with pytest.raises(StopRunError):
        train_policy(store, tiny(), tmp_path / "run", progress=stop_at_5)
    before = sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir())
    with pytest.raises(CheckpointError, match="checkpoint of another config or seed") as caught:
        train_policy(store, tiny(seed=9), tmp_path / "run")
    assert "\n" not in str(caught.value) and "step_00000004" in str(caught.value)
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == before
    other = write_synthetic_store(tmp_path / "other.zarr", n_episodes=6, seed=1, steps=20, num_points=64)
    with pytest.raises(CheckpointError, match="trained on another dataset"):
        train_policy(other, tiny(), tmp_path / "run")
    with pytest.raises(PolicyConfigError, match="store is for task 'synthetic-reach', the config for 'mug-hang'"):
        train_policy(store, tiny(task="mug-hang"), tmp_path / "task")
    assert not (tmp_path / "task").exists()


def test_policy_folder_with_wrong_config_or_without_normaliser_is_one_line(store, tmp_path):
    train_policy(store, tiny(), tmp_path / "small")
    train_policy(store, tiny(down_dims=(8, 16, 32), steps=2), tmp_path / "smaller")
    mixed = tmp_path / "mixed"
    shutil.copytree(tmp_path / "small", mixed)
    shutil.copy(tmp_path / "smaller" / "config.json", mixed / "config.json")
    with pytest.raises(CheckpointError, match="weights were trained with another config") as caught:
        Policy.load(mixed)
    assert "\n" not in str(caught.value) and "policy.safetensors" in str(caught.value)
    (tmp_path / "small" / "normalizer.json").unlink()
    with pytest.raises(CheckpointError, match=r"normalizer\.json: normaliser missing"):
        Policy.load(tmp_path / "small")
    with pytest.raises(CheckpointError, match="no such policy folder"):
        Policy.load(tmp_path / "absent")


def test_act_keeps_the_observation_history_and_returns_the_executed_chunk(store, tmp_path):
    train_policy(store, tiny(steps=4), tmp_path / "p")
    policy = Policy.load(tmp_path / "p")
    data = load_store(store)
    assert (policy.config.n_obs_steps, policy.config.horizon, policy.config.n_action_steps) == (2, 16, 6)
    assert (policy.config.state_dim, policy.config.action_dim, policy.config.num_points) == (9, 8, 64)
    policy.reset(seed=5)
    first = policy.act(data.point_cloud[0], data.state[0])
    second = policy.act(data.point_cloud[1], data.state[1])
    assert first.shape == (6, 8) and first.dtype == np.float32
    generator = torch.Generator().manual_seed(5)
    history0 = (data.point_cloud[[0, 0]][None], data.state[[0, 0]][None])  # the first observation twice
    history1 = (data.point_cloud[[0, 1]][None], data.state[[0, 1]][None])
    assert np.allclose(first, policy.predict(*history0, generator)[0, 1:7], atol=1e-5)
    assert np.allclose(second, policy.predict(*history1, generator)[0, 1:7], atol=1e-5)
    policy.reset(seed=5)
    assert np.allclose(policy.act(data.point_cloud[0], data.state[0]), first, atol=1e-6)
    with pytest.raises(ValueError, match="state has 7 dims"):
        policy.act(data.point_cloud[0], data.state[0][:7])


def test_one_episode_is_reproduced(tmp_path):
    """Overfitting a single episode: the policy gives back that episode's own actions."""
    single = write_synthetic_store(tmp_path / "one.zarr", n_episodes=1, seed=7, steps=20, num_points=64)
    result = train_policy(single, tiny(steps=250, batch_size=12, lr=3e-3, checkpoint_every=1000), tmp_path / "p")
    first, last = np.mean(result.losses[:10]), result.final_loss
    assert last < first / 20, (first, last)  # the loss falls (measured: 0.55 -> 0.007)
    report = evaluate_offline(Policy.load(tmp_path / "p"), single)
    assert report.mse < 0.03 and report.ratio_to_mean_action < 0.12, report  # measured: 0.008 and 0.035
