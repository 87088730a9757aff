"""How well a policy predicts a held-out store's actions, without a simulator.

For every window of the held-out store (DP3's windows, up to ``max_windows`` of them evenly spread),
the policy sees the window's To observations and predicts Tp actions by DDIM; the Ta it would
execute (``pred[To-1 : To-1+Ta]``) are compared with the store's, in the training normaliser's
units ([-1, 1] over the training set's range per dimension), so every dimension counts alike.
The reference that puts the figure in scale is the mean action of the held-out store itself: a
constant guess, and a generous one, since it knows the held-out mean.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from affordgen_ops.policy.dataset import EpisodeStore, WindowDataset, load_store
from affordgen_ops.policy.errors import DatasetError
from affordgen_ops.policy.inference import Policy, executed_slice


@dataclass(frozen=True)
class OfflineReport:
    """Mean squared errors in normalised units: per action dimension and overall."""

    dataset: str
    windows: int
    mse: float
    mse_per_dim: list[float]
    mean_action_mse: float
    mean_action_mse_per_dim: list[float]
    ratio_to_mean_action: float  #: mse / mean_action_mse (lower is better; 1 = no better than a constant)

    def to_dict(self) -> dict:
        return asdict(self)


def evaluate_offline(policy: Policy, dataset: EpisodeStore | Path | str, max_windows: int = 512,
                     batch_size: int = 64, seed: int = 0) -> OfflineReport:
    """The policy's action error on a held-out store (see the module's docstring)."""
    store = dataset if isinstance(dataset, EpisodeStore) else load_store(dataset)
    config = policy.config
    if store.state_dim != config.state_dim or store.action_dim != config.action_dim:
        raise DatasetError(store.path, f"store has state/action dims {store.state_dim}/{store.action_dim}, "
                                       f"the policy {config.state_dim}/{config.action_dim}")
    if config.task and store.task and store.task != config.task:
        raise DatasetError(store.path, f"store is for task {store.task!r}, the policy for {config.task!r}")
    windows = WindowDataset(store, config.horizon, config.n_obs_steps, config.n_action_steps)
    chosen = np.unique(np.linspace(0, len(windows) - 1, min(max_windows, len(windows))).round().astype(int))
    executed = executed_slice(config)
    generator = torch.Generator().manual_seed(seed)
    norm = policy.normalizer
    errors, truths = [], []
    for begin in range(0, len(chosen), batch_size):
        batch = windows.batch(chosen[begin:begin + batch_size])
        predicted = policy.predict(batch.point_cloud, batch.state, generator)[:, executed]
        truth = batch.action[:, executed]
        errors.append((norm.normalize("action", predicted) - norm.normalize("action", truth)) ** 2)
        truths.append(norm.normalize("action", truth))
    squared = np.concatenate(errors).reshape(-1, config.action_dim)
    truth = np.concatenate(truths).reshape(-1, config.action_dim)
    baseline = (truth - truth.mean(axis=0)) ** 2
    mse, base = float(squared.mean()), float(baseline.mean())
    return OfflineReport(
        dataset=str(store.path), windows=len(chosen), mse=mse, mse_per_dim=squared.mean(axis=0).tolist(),
        mean_action_mse=base, mean_action_mse_per_dim=baseline.mean(axis=0).tolist(),
        ratio_to_mean_action=mse / base if base > 0 else float("inf"),
    )
