"""Reading DP3 stores: the windows DP3's sampler makes, the To/Tp/Ta slices, and unusable stores."""

from __future__ import annotations

import numpy as np
import pytest

from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.dataset import WindowDataset, load_store, window_starts
from affordgen_ops.policy.errors import DatasetError
from affordgen_ops.policy.inference import executed_slice
from affordgen_ops.policy.synthetic import make_episodes, write_store, write_synthetic_store

TO, TP, TA = 2, 16, 6


def counting_store(path, lengths=(10, 20)):
    """A store whose every value is its own step index, so a window shows which steps it took."""
    n = sum(lengths)
    steps = np.arange(n, dtype=np.float32)
    cloud = np.repeat(steps[:, None, None], 4, axis=1).repeat(3, axis=2)
    state = np.repeat(steps[:, None], 9, axis=1)
    action = np.repeat(steps[:, None], 8, axis=1)
    return write_store(path, cloud, state, action, np.cumsum(lengths).astype(np.int64), {"task": "mug-hang"})


def test_store_round_trip_and_layout(tmp_path):
    path = write_synthetic_store(tmp_path / "s.zarr", n_episodes=3, seed=0, steps=12, num_points=32)
    store = load_store(path)
    assert (store.n_episodes, store.n_steps, store.state_dim, store.action_dim, store.num_points) == (3, 36, 9, 8, 32)
    assert store.episode_ends.tolist() == [12, 24, 36] and store.task == "synthetic-reach"
    import zarr

    root = zarr.open_group(str(path), mode="r")
    assert root["data/point_cloud"].compressor.cname == "zstd" and root["data/point_cloud"].dtype == np.float32
    assert root["meta/episode_ends"].dtype == np.int64
    again = load_store(write_synthetic_store(tmp_path / "t.zarr", n_episodes=3, seed=0, steps=12, num_points=32))
    assert again.fingerprint == store.fingerprint  # the same seed writes the same store


def test_windows_pad_at_episode_borders_like_dp3s_sampler(tmp_path):
    store = load_store(counting_store(tmp_path / "c.zarr"))
    windows = window_starts(store.episode_ends, TP, TO, TA)
    # per episode: starts from -(To-1) to length - Tp + Ta - 1; an episode shorter than that gets one window
    assert len(windows) == 1 + (20 - TP + TA + TO - 1)
    data = WindowDataset(store, TP, TO, TA)
    first = data.batch(np.array([1]))  # the second episode's first window (steps 10..29)
    assert first.state[0, :, 0].tolist() == [10, 10]  # the first observation repeated (pad before)
    assert first.action[0, :, 0].tolist() == [10, 10, *range(11, 25)]
    last = data.batch(np.array([len(data) - 1]))
    assert last.state[0, :, 0].tolist() == [19, 20]
    assert last.action[0, :, 0].tolist() == [*range(19, 30), 29, 29, 29, 29, 29]  # the last step repeated
    short = data.batch(np.array([0]))  # the 10-step episode: clipped to its own steps, never the next episode's
    assert short.action[0, :, 0].max() == 9 and short.point_cloud.shape == (1, TO, 4, 3)


def test_executed_actions_start_at_the_newest_observation(tmp_path):
    store = load_store(counting_store(tmp_path / "c.zarr", lengths=(40,)))
    config = PolicyConfig.from_preset("cpu", device="cpu")
    data = WindowDataset(store, TP, TO, TA)
    batch = data.batch(np.arange(len(data)))
    executed = batch.action[:, executed_slice(config), 0]
    newest = batch.state[:, -1, 0]
    assert executed.shape == (len(data), TA)
    assert np.array_equal(executed, np.minimum(newest[:, None] + np.arange(TA), 39))


def _write_bad(tmp_path, name, **change):
    cloud, state, action, ends = make_episodes(2, seed=0, steps=10, num_points=16)
    arrays = {"point_cloud": cloud, "state": state, "action": action, "episode_ends": ends}
    arrays.update(change)
    return write_store(tmp_path / name, arrays["point_cloud"], arrays["state"], arrays["action"],
                       arrays["episode_ends"])


def test_unusable_stores_are_one_line_naming_the_store(tmp_path):
    _, state, action, _ = make_episodes(2, seed=0, steps=10, num_points=16)
    nan_action = action.copy()
    nan_action[13, 2] = np.nan
    cases = {
        "nan.zarr": ({"action": nan_action}, "data/action has 1 NaN/inf values (first at step 13)"),
        "short.zarr": ({"state": state[:-3]}, "mismatched lengths: point_cloud 20, state 17, action 20"),
        "ends.zarr": ({"episode_ends": np.array([10, 15], dtype=np.int64)}, "meta/episode_ends must rise"),
    }
    for name, (change, message) in cases.items():
        path = _write_bad(tmp_path, name, **change)
        with pytest.raises(DatasetError) as caught:
            load_store(path)
        text = str(caught.value)
        assert "\n" not in text and str(path) in text and message in text, text

    import zarr

    root = zarr.open_group(str(tmp_path / "nokeys.zarr"), mode="w")
    root.create_dataset("data/agent_pos", data=state)
    with pytest.raises(DatasetError, match="not a DP3 store: missing data/point_cloud, data/state, data/action"):
        load_store(tmp_path / "nokeys.zarr")
    (tmp_path / "plain").mkdir()
    with pytest.raises(DatasetError, match="not a zarr store"):
        load_store(tmp_path / "plain")
    with pytest.raises(DatasetError, match="no such DP3 zarr store"):
        load_store(tmp_path / "absent.zarr")
