"""DP3's exponential moving average of the weights, which inference uses instead of the raw ones.

The decay warms up as ``1 - (1 + step)^-power`` (power 0.75: 0 at the first step, 0.9 after ~20,
0.99 after ~460), capped at ``max_decay``, exactly as DP3's EMAModel and diffusers'
``EMAModel(use_ema_warmup=True, inv_gamma=1)``. It is written here rather than taken from diffusers
because importing ``diffusers.training_utils`` pulls in every diffusers model and transformers
(seconds per process, on every CLI call and test).
"""

from __future__ import annotations

import torch
from torch import nn


def ema_decay(step: int, power: float = 0.75, max_decay: float = 0.9999) -> float:
    """Decay used at optimiser step ``step`` (1-based, as counted after the step)."""
    since = step - 1
    if since <= 0:
        return 0.0
    return min(1.0 - (1.0 + since) ** -power, max_decay)


class WeightAverage:
    """A shadow copy of a model's parameters, pulled toward them after every optimiser step."""

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999) -> None:
        self.power = power
        self.max_decay = max_decay
        self.step_count = 0
        self.shadow = {name: p.detach().clone() for name, p in model.named_parameters()}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.step_count += 1
        decay = ema_decay(self.step_count, self.power, self.max_decay)
        for name, param in model.named_parameters():
            self.shadow[name].lerp_(param.detach(), 1.0 - decay)

    def state_dict(self, model: nn.Module) -> dict[str, torch.Tensor]:
        """The model's state dict with the averaged parameters in place of its own (buffers as they are)."""
        return {name: self.shadow.get(name, value).detach().cpu().clone() for name, value in model.state_dict().items()}

    def load(self, weights: dict[str, torch.Tensor], step_count: int) -> None:
        for name, shadow in self.shadow.items():
            shadow.copy_(weights[name])
        self.step_count = step_count
