"""What a DP3 policy is and how it is trained: one frozen dataclass, two named presets.

``cpu`` is small enough to train on a 2-core machine; ``full`` is DP3's published denoiser
(down_dims [512, 1024, 2048], about 255M parameters) meant for a GPU. Everything else (encoder,
horizons, noise schedule, optimiser) is DP3's and the paper's and is shared by both presets.
A config is saved beside every checkpoint as JSON, and a checkpoint only loads with its own.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from affordgen_ops.policy.errors import PolicyConfigError

#: The paper: To = 2, Tp = 16, Ta = 6, except for shoe-organize's long task (Ta = 16, "to avoid getting stuck").
N_OBS_STEPS = 2
HORIZON = 16
N_ACTION_STEPS = 6
N_ACTION_STEPS_BY_TASK = {"shoe-organize": 16}

#: Per-preset model size and trainer defaults. The CPU batch is small: a step of the encoder on
#: batch x To x 1024 points dominates the CPU's time (see benchmarks/policy_speed.py).
PRESETS: dict[str, dict[str, Any]] = {
    "cpu": {"down_dims": (64, 128, 256), "batch_size": 64, "steps": 2000},
    "full": {"down_dims": (512, 1024, 2048), "batch_size": 512, "steps": 100_000},
}


def default_device() -> str:
    """``cuda`` when a GPU is visible, else ``cpu``."""
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def n_action_steps_for(task: str | None) -> int:
    return N_ACTION_STEPS_BY_TASK.get(task or "", N_ACTION_STEPS)


@dataclass(frozen=True)
class PolicyConfig:
    """A DP3 policy's architecture, horizons, noise schedule and training settings.

    ``steps`` counts optimiser steps; ``epochs``, when set, overrides it with
    ``epochs x ceil(windows / batch_size)`` once the dataset is known. ``warmup_steps`` is DP3's 500,
    cut to a tenth of the run when the run is shorter than ten warm-ups (a 300-step CPU run would
    otherwise never leave its warm-up and never reach the cosine's decay).
    """

    preset: str = "cpu"
    #: the store's task (a ``conventions.TASKS`` name, or e.g. ``synthetic-reach`` for the synthetic store)
    task: str | None = None
    # shapes (state_dim, action_dim and num_points come from the dataset when left at 0)
    state_dim: int = 0
    action_dim: int = 0
    num_points: int = 0
    n_obs_steps: int = N_OBS_STEPS
    horizon: int = HORIZON
    n_action_steps: int = N_ACTION_STEPS
    # encoder (DP3's PointNetEncoderXYZ and its state MLP)
    point_channels: tuple[int, ...] = (64, 128, 256)
    point_feature_dim: int = 64
    state_feature_dim: int = 64
    # denoiser (DP3's ConditionalUnet1D)
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    # noise schedule (DDIM, as DP3)
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: str = "sample"
    # optimisation
    steps: int = 2000
    epochs: int | None = None
    batch_size: int = 64
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    lr_scheduler: str = "cosine"
    warmup_steps: int = 500
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    checkpoint_every: int = 500
    seed: int = 0
    device: str = field(default_factory=default_device)

    def __post_init__(self) -> None:
        for name in ("down_dims", "point_channels", "betas"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.preset not in PRESETS:
            raise PolicyConfigError(f"unknown policy preset {self.preset!r} (known: {', '.join(PRESETS)})")
        if not 1 <= self.n_obs_steps <= self.horizon:
            raise PolicyConfigError(f"n_obs_steps {self.n_obs_steps} must lie in [1, horizon={self.horizon}]")
        if not 1 <= self.n_action_steps <= self.horizon:
            raise PolicyConfigError(f"n_action_steps {self.n_action_steps} must lie in [1, horizon={self.horizon}]")
        if self.horizon % (2 ** (len(self.down_dims) - 1)):
            raise PolicyConfigError(f"horizon {self.horizon} must be divisible by 2^{len(self.down_dims) - 1} "
                                    f"for down_dims {list(self.down_dims)}")
        if any(d % self.n_groups for d in self.down_dims):
            raise PolicyConfigError(f"down_dims {list(self.down_dims)} must be multiples of n_groups={self.n_groups}")
        if self.steps < 1 or self.batch_size < 1 or (self.epochs is not None and self.epochs < 1):
            raise PolicyConfigError("steps, epochs and batch_size must be positive")
        if self.checkpoint_every < 1:
            raise PolicyConfigError("checkpoint_every must be positive")
        if self.prediction_type not in ("sample", "epsilon"):
            raise PolicyConfigError(f"prediction_type must be 'sample' or 'epsilon', not {self.prediction_type!r}")

    @classmethod
    def from_preset(cls, preset: str, task: str | None = None, **overrides: Any) -> PolicyConfig:
        """A preset's config, with the task's Ta (shoe-organize: 16) and any field overridden."""
        if preset not in PRESETS:
            raise PolicyConfigError(f"unknown policy preset {preset!r} (known: {', '.join(PRESETS)})")
        values: dict[str, Any] = {"preset": preset, "task": task, "n_action_steps": n_action_steps_for(task)}
        values.update(PRESETS[preset])
        values.update({k: v for k, v in overrides.items() if v is not None})
        unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise PolicyConfigError(f"unknown policy config field(s): {', '.join(sorted(unknown))}")
        return cls(**values)

    def with_shapes(self, state_dim: int, action_dim: int, num_points: int, task: str | None) -> PolicyConfig:
        """This config with the dataset's dimensions (and its task, when the config names none)."""
        chosen_task = self.task or task
        ta = self.n_action_steps
        if self.task is None and chosen_task is not None and ta == N_ACTION_STEPS:
            ta = n_action_steps_for(chosen_task)
        return dataclasses.replace(self, state_dim=state_dim, action_dim=action_dim, num_points=num_points,
                                   task=chosen_task, n_action_steps=ta)

    @property
    def executed_steps(self) -> int:
        """How many actions a chunk executes: Ta, or fewer when To - 1 + Ta passes the horizon.

        The executed slice is DP3's ``pred[To-1 : To-1+Ta]`` cut at Tp, so shoe-organize's Ta = 16
        with To = 2 and Tp = 16 executes 15 actions, as DP3's own slicing does with these numbers.
        """
        return min(self.n_action_steps, self.horizon - self.n_obs_steps + 1)

    def warmup_for(self, total_steps: int) -> int:
        """DP3's 500 warm-up steps, or a tenth of a run shorter than ten warm-ups."""
        return self.warmup_steps if total_steps >= 10 * self.warmup_steps else max(1, total_steps // 10)

    # -- (de)serialisation ------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        for name in ("down_dims", "point_channels", "betas"):
            data[name] = list(data[name])
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise PolicyConfigError(f"unknown policy config field(s): {', '.join(sorted(unknown))}")
        return cls(**data)

    def architecture(self) -> dict[str, Any]:
        """The fields that decide the weights' shapes and meaning (not how long or where they train)."""
        keys = ("state_dim", "action_dim", "n_obs_steps", "horizon", "point_channels", "point_feature_dim",
                "state_feature_dim", "down_dims", "kernel_size", "n_groups", "diffusion_step_embed_dim",
                "num_train_timesteps", "beta_schedule", "clip_sample", "prediction_type")
        data = self.to_dict()
        return {k: data[k] for k in keys}

    def training_identity(self) -> str:
        """A hash of everything that changes the trained weights (not the device nor checkpoint spacing).

        A resumed run must carry the same identity as the checkpoint it resumes from.
        """
        data = self.to_dict()
        for key in ("device", "checkpoint_every", "num_inference_steps", "n_action_steps"):
            data.pop(key)
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]
