"""Train a DP3 policy on a DP3 store: AdamW, cosine schedule with warm-up, EMA, resumable and deterministic.

Every random draw of step ``k`` (which windows, which noise, which diffusion steps) comes from a
generator seeded by ``(seed, k)`` and the epoch's shuffle from ``(seed, epoch)``, so a run resumed
from its checkpoint at step k continues exactly as the uninterrupted run would have, and on the CPU
the same store, config and seed give the same weights bit for bit.

Checkpoints (``checkpoint.save_training_state``) are written every ``checkpoint_every`` steps into
``checkpoint_dir``; a new run with the same config, seed and store resumes from the newest one. A
checkpoint of another config or store is an error, never silently mixed in.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from affordgen_ops.policy import checkpoint as ckpt
from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.dataset import EpisodeStore, WindowBatch, WindowDataset, load_store
from affordgen_ops.policy.ema import WeightAverage
from affordgen_ops.policy.errors import CheckpointError, PolicyConfigError
from affordgen_ops.policy.model import DP3Model, make_noise_scheduler, parameter_count
from affordgen_ops.policy.normalizer import LimitsNormalizer

#: The final loss is the mean over this many last steps: one step's loss swings with its random
#: diffusion steps.
FINAL_LOSS_WINDOW = 50


@dataclass(frozen=True)
class StepReport:
    """What a progress callback sees after each optimiser step."""

    step: int
    total_steps: int
    loss: float
    lr: float
    seconds: float


@dataclass(frozen=True)
class TrainResult:
    folder: Path
    config: PolicyConfig
    steps: int
    final_loss: float
    seconds: float
    losses: list[float]
    resumed_from: int
    parameters: int


def total_steps(config: PolicyConfig, n_windows: int) -> int:
    """``steps``, or ``epochs`` x batches per epoch when the config counts epochs."""
    if config.epochs is None:
        return config.steps
    return config.epochs * steps_per_epoch(n_windows, config.batch_size)


def steps_per_epoch(n_windows: int, batch_size: int) -> int:
    """Full batches per epoch (the rest of the shuffle is dropped, as a drop_last loader would)."""
    return max(1, n_windows // batch_size)


class BatchSchedule:
    """Which windows step k trains on: epoch e's shuffle comes from (seed, e), its k-th slice is the batch."""

    def __init__(self, n_windows: int, batch_size: int, seed: int) -> None:
        self.n_windows = n_windows
        self.batch_size = min(batch_size, n_windows)
        self.per_epoch = steps_per_epoch(n_windows, self.batch_size)
        self.seed = seed
        self._epoch = -1
        self._order = np.arange(n_windows)

    def indices(self, step: int) -> np.ndarray:
        epoch, position = divmod(step, self.per_epoch)
        if epoch != self._epoch:
            self._order = np.random.default_rng([self.seed, epoch]).permutation(self.n_windows)
            self._epoch = epoch
        return self._order[position * self.batch_size:(position + 1) * self.batch_size]


def step_generator(seed: int, step: int) -> torch.Generator:
    """The CPU generator of step ``step``'s noise and diffusion steps."""
    entropy = np.random.default_rng([seed, step, 1]).integers(0, 2**62)
    return torch.Generator().manual_seed(int(entropy))


def to_device(batch: WindowBatch, normalizer: LimitsNormalizer, device: str) -> tuple[torch.Tensor, ...]:
    """A batch as normalised float32 tensors on ``device``."""
    return tuple(normalizer.normalize(name, torch.from_numpy(np.ascontiguousarray(getattr(batch, name))).to(device))
                 for name in ("point_cloud", "state", "action"))


def make_optimizer(model: torch.nn.Module, config: PolicyConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas, weight_decay=config.weight_decay)


def make_lr_scheduler(optimizer: torch.optim.Optimizer, config: PolicyConfig, steps: int):
    from diffusers.optimization import get_scheduler

    return get_scheduler(config.lr_scheduler, optimizer, num_warmup_steps=config.warmup_for(steps),
                         num_training_steps=steps)


def prepare_config(config: PolicyConfig, store: EpisodeStore) -> PolicyConfig:
    """The config with the store's dimensions; a store of another task than the config names is refused."""
    if config.task is not None and store.task is not None and store.task != config.task:
        raise PolicyConfigError(f"{store.path}: store is for task {store.task!r}, the config for {config.task!r}")
    if (config.state_dim and config.state_dim != store.state_dim) or (
            config.action_dim and config.action_dim != store.action_dim):
        raise PolicyConfigError(f"{store.path}: store has state/action dims {store.state_dim}/{store.action_dim}, "
                                f"the config {config.state_dim}/{config.action_dim}")
    return config.with_shapes(store.state_dim, store.action_dim, store.num_points, store.task)


def train_policy(
    dataset: EpisodeStore | Path | str,
    config: PolicyConfig,
    out_dir: Path | str,
    checkpoint_dir: Path | str | None = None,
    progress: Callable[[StepReport], None] | None = None,
    on_checkpoint: Callable[[Path], None] | None = None,
) -> TrainResult:
    """Train (or resume) a policy and write its folder (``checkpoint.save_policy``) into ``out_dir``.

    ``checkpoint_dir`` defaults to ``out_dir/checkpoints`` and is removed once the policy is written.
    ``progress`` is called after every step (an exception it raises stops the run, as a kill would);
    ``on_checkpoint`` with each checkpoint folder once it is written (to copy it where a later run on another
    machine finds it: the asset publishes it to a shared storage root).
    """
    store = dataset if isinstance(dataset, EpisodeStore) else load_store(dataset)
    config = prepare_config(config, store)
    out_dir = Path(out_dir)
    checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir is not None else out_dir / "checkpoints"
    device = torch.device(config.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise PolicyConfigError("device 'cuda' asked for but no GPU is visible (use device='cpu')")

    windows = WindowDataset(store, config.horizon, config.n_obs_steps, config.n_action_steps)
    steps = total_steps(config, len(windows))
    normalizer = LimitsNormalizer.fit(store.action, store.state, store.point_cloud)
    torch.manual_seed(config.seed)
    model = DP3Model(config).to(device)
    scheduler = make_noise_scheduler(config)
    optimizer = make_optimizer(model, config)
    lr_scheduler = make_lr_scheduler(optimizer, config, steps)
    ema = WeightAverage(model, config.ema_power, config.ema_max_decay)
    schedule = BatchSchedule(len(windows), config.batch_size, config.seed)

    losses: list[float] = []
    start, seconds_before = 0, 0.0
    ckpt.remove_unfinished(checkpoint_dir)
    found = ckpt.completed_checkpoints(checkpoint_dir)
    if found:
        state = ckpt.load_training_state(found[-1])
        if state.identity != config.training_identity():
            raise CheckpointError(found[-1], "checkpoint of another config or seed (remove the folder to start over)")
        if state.dataset != store.fingerprint:
            raise CheckpointError(found[-1], f"checkpoint trained on another dataset than {store.path}")
        ckpt.load_weights_into(model, state.raw, found[-1])
        optimizer.load_state_dict(state.optimizer)
        lr_scheduler.load_state_dict(state.lr_scheduler)
        ema.load(state.ema, state.ema_step)
        start, losses, seconds_before = state.step, list(state.losses), state.seconds

    clock = time.perf_counter()
    model.train()
    for step in range(start, steps):
        point_cloud, obs_state, action = to_device(windows.batch(schedule.indices(step)), normalizer, config.device)
        loss = model.loss(scheduler, point_cloud, obs_state, action, step_generator(config.seed, step))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        lr_scheduler.step()
        ema.update(model)
        losses.append(float(loss.detach()))
        elapsed = seconds_before + time.perf_counter() - clock
        done = step + 1
        if done % config.checkpoint_every == 0 and done < steps:
            saved = ckpt.save_training_state(checkpoint_dir, _training_state(done, model, ema, optimizer,
                                                                             lr_scheduler, losses, config, store,
                                                                             elapsed))
            if on_checkpoint is not None:
                on_checkpoint(saved)
        if progress is not None:
            progress(StepReport(done, steps, losses[-1], lr_scheduler.get_last_lr()[0], elapsed))

    seconds = seconds_before + time.perf_counter() - clock
    final_loss = float(np.mean(losses[-FINAL_LOSS_WINDOW:])) if losses else float("nan")
    training: dict[str, Any] = {
        "steps": steps, "final_loss": final_loss, "seconds": seconds, "losses": losses, "resumed_from": start,
        "dataset": str(store.path), "dataset_fingerprint": store.fingerprint, "episodes": store.n_episodes,
        "windows": len(windows), "warmup_steps": config.warmup_for(steps), "parameters": parameter_count(model),
        "device": config.device,
    }
    ckpt.save_policy(out_dir, config, normalizer, _state_dict(model), ema.state_dict(model), training)
    shutil.rmtree(checkpoint_dir, ignore_errors=True)
    return TrainResult(out_dir, config, steps, final_loss, seconds, losses, start, parameter_count(model))


def _state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


def _training_state(step: int, model: torch.nn.Module, ema: WeightAverage, optimizer: torch.optim.Optimizer,
                    lr_scheduler: torch.optim.lr_scheduler.LRScheduler, losses: list[float], config: PolicyConfig,
                    store: EpisodeStore, seconds: float) -> ckpt.TrainingState:
    return ckpt.TrainingState(
        step=step, raw=_state_dict(model), ema=ema.state_dict(model), optimizer=optimizer.state_dict(),
        lr_scheduler=lr_scheduler.state_dict(), ema_step=ema.step_count, losses=list(losses),
        identity=config.training_identity(), dataset=store.fingerprint, seconds=seconds,
    )


def lr_at(config: PolicyConfig, steps: int) -> list[float]:
    """The learning rate of every step of a run of ``steps`` steps (for the docs and tests)."""
    param = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.AdamW([param], lr=config.lr)
    sched = make_lr_scheduler(optimizer, config, steps)
    rates = []
    for _ in range(steps):
        rates.append(sched.get_last_lr()[0])
        optimizer.step()
        sched.step()
    return rates

