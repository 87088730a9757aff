"""A trained policy as a controller: ``Policy.load(folder)``, ``reset()``, then ``act(cloud, state)`` per chunk.

Usable from a notebook or an evaluation loop without Dagster::

    policy = Policy.load("storage/policy/mug_hang/affordgen_20x50")
    policy.reset()
    actions = policy.act(point_cloud, state)  # (Ta, A): execute all, then observe and act again

The policy keeps the last To observations itself. Right after ``reset`` it has seen one, and repeats
it To times (as DP3's multi-step wrapper does on an environment reset). It predicts Tp actions, and
hands back the Ta that start at the newest observation: ``pred[To-1 : To-1+Ta]`` (cut at Tp, as DP3
slices: shoe-organize's To = 2, Tp = 16, Ta = 16 executes 15).
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from affordgen_ops.policy import checkpoint as ckpt
from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.model import DP3Model, make_noise_scheduler
from affordgen_ops.policy.normalizer import LimitsNormalizer


def executed_slice(config: PolicyConfig) -> slice:
    """The steps of a predicted Tp-step sequence that the robot executes (``config.executed_steps`` of them)."""
    start = config.n_obs_steps - 1
    return slice(start, start + config.executed_steps)


class Policy:
    """A DP3 policy with its normaliser and its observation history."""

    def __init__(self, model: DP3Model, normalizer: LimitsNormalizer, config: PolicyConfig,
                 device: str = "cpu", seed: int = 0, training: dict | None = None, trace: bool = True) -> None:
        self.model = model.to(device).eval()
        self.normalizer = normalizer
        self.config = config
        self.device = device
        self.training = training or {}
        self.scheduler = make_noise_scheduler(config)
        self._seed = seed
        #: the last To observations' encoder features (each step is encoded once, when it arrives)
        self._history: deque[torch.Tensor] = deque(maxlen=config.n_obs_steps)
        self._generator = torch.Generator().manual_seed(seed)
        self._trace = trace and torch.device(device).type == "cpu"
        self._traced: dict[int, Callable] = {}

    @classmethod
    def load(cls, folder: Path | str, device: str | None = None, weights: str = "ema", seed: int = 0) -> Policy:
        """Load a policy folder (``ema`` weights by default, ``raw`` for the optimiser's own)."""
        folder = Path(folder)
        files = ckpt.load_policy_files(folder)
        model = DP3Model(files.config)
        ckpt.load_weights_into(model, files.ema if weights == "ema" else files.raw, folder / ckpt.WEIGHTS_FILE)
        return cls(model, files.normalizer, files.config, device or "cpu", seed, files.training)

    def reset(self, seed: int | None = None) -> None:
        """Forget the observation history (a new episode); re-seed the sampler's noise."""
        self._history.clear()
        self._generator = torch.Generator().manual_seed(self._seed if seed is None else seed)

    def _check(self, point_cloud: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cloud = np.asarray(point_cloud, dtype=np.float32)
        state = np.asarray(state, dtype=np.float32).reshape(-1)
        if cloud.ndim != 2 or cloud.shape[1] < 3:
            raise ValueError(f"point_cloud must be (points, 3), got {cloud.shape}")
        if self.config.num_points and cloud.shape[0] != self.config.num_points:
            raise ValueError(f"point_cloud has {cloud.shape[0]} points, the policy was trained on "
                             f"{self.config.num_points}")
        if state.shape[0] != self.config.state_dim:
            raise ValueError(f"state has {state.shape[0]} dims, the policy expects {self.config.state_dim}")
        return cloud[:, :3], state

    def act(self, point_cloud: np.ndarray, state: np.ndarray) -> np.ndarray:
        """The next Ta actions (Ta, A) for the newest observation (world-frame cloud, robot state)."""
        cloud, state = self._check(point_cloud, state)
        norm = self.normalizer
        with torch.inference_mode():
            features = self.model.encoder.step_features(
                norm.normalize("point_cloud", torch.from_numpy(cloud)[None].to(self.device)),
                norm.normalize("state", torch.from_numpy(state)[None].to(self.device)))
            if not self._history:
                self._history.extend([features] * self.config.n_obs_steps)
            else:
                self._history.append(features)
            sample = self.model.sample_from_condition(self.scheduler, torch.cat(list(self._history), dim=-1),
                                                      self._generator, self._denoiser_run(1))
        actions = norm.unnormalize("action", sample).cpu().numpy().astype(np.float32)
        return actions[0, executed_slice(self.config)]

    def predict(self, point_cloud: np.ndarray, state: np.ndarray,
                generator: torch.Generator | None = None) -> np.ndarray:
        """Whole predicted sequences (B, Tp, A) for batches of To-step observations (B, To, N, 3), (B, To, D)."""
        norm = self.normalizer
        cloud_t = norm.normalize("point_cloud", torch.from_numpy(np.ascontiguousarray(point_cloud)).to(self.device))
        state_t = norm.normalize("state", torch.from_numpy(np.ascontiguousarray(state)).to(self.device))
        with torch.inference_mode():
            sample = self.model.sample(self.scheduler, cloud_t, state_t, generator or self._generator,
                                       self._denoiser_run(state_t.shape[0]))
        return norm.unnormalize("action", sample).cpu().numpy().astype(np.float32)

    def _denoiser_run(self, batch: int) -> Callable | None:
        """The U-Net traced by TorchScript for this batch size (CPU only; None: run it eagerly).

        The U-Net runs ten times per chunk, and at batch 1 on a CPU the Python around its ~250 small
        operations costs about as much as the arithmetic (benchmarks/policy_speed.py); the traced copy
        computes the same numbers without it.
        """
        if not self._trace:
            return None
        if batch not in self._traced:
            denoiser = self.model.denoiser
            sample = torch.zeros(batch, self.config.horizon, self.config.action_dim)
            cond = torch.zeros(batch, self.config.n_obs_steps * self.model.encoder.step_dim)
            films = denoiser.modulations(torch.zeros(batch, dtype=torch.long), cond)
            with warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore")
                self._traced[batch] = torch.jit.trace_module(denoiser, {"run": (sample, films)}).run
        return self._traced[batch]
