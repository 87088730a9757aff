"""DP3's denoiser: a 1D U-Net over the action sequence, conditioned by FiLM on the step and the observation.

The sequence (B, Tp, A) is treated as A channels over Tp time steps. Every residual block gets the
diffusion step's embedding concatenated with the observation features and turns them into a
per-channel scale and bias (FiLM). Each level halves the time axis, so Tp must be divisible by
2^(levels - 1). Convolutions use kernel 5, GroupNorm 8 groups and Mish, as DP3 publishes them.
"""

from __future__ import annotations

import itertools
import math

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn


def sinusoidal_embedding(timesteps: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer-style sin/cos embedding of the diffusion step, (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=timesteps.device) / (half - 1))
    angles = timesteps.float()[:, None] * freqs[None, :]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class MatmulConv1d(nn.Conv1d):
    """A Conv1d padded by kernel // 2, computed as one matrix product over unfolded windows.

    Same weights and result as ``nn.Conv1d`` (``tests/test_policy_model.py`` checks it); on this torch
    CPU build conv1d over short sequences takes a slow im2col path, about 5x slower at batch 1, and
    the denoiser runs ten times per action chunk. On a GPU the usual kernel runs.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1) -> None:
        super().__init__(in_channels, out_channels, kernel_size, stride=stride, padding=kernel_size // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.is_cuda:
            return super().forward(x)
        batch, channels = x.shape[:2]
        k, pad = self.kernel_size[0], self.padding[0]
        windows = F.pad(x, (pad, pad)).unfold(2, k, self.stride[0])  # (B, C, T', k)
        length = windows.shape[2]
        windows = windows.permute(0, 2, 1, 3).reshape(batch * length, channels * k)
        out = F.linear(windows, self.weight.reshape(self.out_channels, -1), self.bias)
        return out.reshape(batch, length, self.out_channels).transpose(1, 2)


class MatmulConvTranspose1d(nn.ConvTranspose1d):
    """A ConvTranspose1d computed as one matrix product and an overlap-add (``F.fold``), for the same reason."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.is_cuda:
            return super().forward(x)
        batch, channels, length = x.shape
        k, stride, pad = self.kernel_size[0], self.stride[0], self.padding[0]
        columns = x.transpose(1, 2).reshape(batch * length, channels) @ self.weight.reshape(channels, -1)
        columns = columns.reshape(batch, length, -1).transpose(1, 2)  # (B, O * k, T)
        full = (length - 1) * stride + k
        out = F.fold(columns, output_size=(1, full), kernel_size=(1, k), stride=(1, stride))[:, :, 0]
        return out[:, :, pad:full - pad] + self.bias[None, :, None]


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            MatmulConv1d(in_channels, out_channels, kernel_size),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the condition scales and shifts the first one's output per channel."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.first = ConvBlock(in_channels, out_channels, kernel_size, n_groups)
        self.second = ConvBlock(out_channels, out_channels, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.skip = MatmulConv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        self.out_channels = out_channels

    def modulation(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The condition's per-channel (scale, bias), each (B, C, 1)."""
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        return scale, bias

    def forward(self, x: torch.Tensor, modulation: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        scale, bias = modulation
        h = self.second(scale * self.first(x) + bias)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """(B, Tp, A) noisy actions, (B,) steps, (B, G) global condition -> (B, Tp, A)."""

    def __init__(self, action_dim: int, global_cond_dim: int, down_dims: tuple[int, ...] = (64, 128, 256),
                 kernel_size: int = 5, n_groups: int = 8, step_embed_dim: int = 128) -> None:
        super().__init__()
        self.step_embed_dim = step_embed_dim
        self.step_encoder = nn.Sequential(
            nn.Linear(step_embed_dim, 4 * step_embed_dim), nn.Mish(), nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        widths = [action_dim, *down_dims]
        pairs = list(itertools.pairwise(widths))

        def block(cin: int, cout: int) -> FiLMResidualBlock:
            return FiLMResidualBlock(cin, cout, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for level, (cin, cout) in enumerate(pairs):
            last = level == len(pairs) - 1
            self.down.append(nn.ModuleList([
                block(cin, cout), block(cout, cout),
                MatmulConv1d(cout, cout, 3, stride=2) if not last else nn.Identity(),
            ]))
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        # As in DP3, every up level upsamples (undoing the down levels' halvings) and the finest
        # level's skip goes unused: the up path joins the skips of the coarser levels only.
        for cin, cout in reversed(pairs[1:]):
            self.up.append(nn.ModuleList([
                block(2 * cout, cin), block(cin, cin), MatmulConvTranspose1d(cin, cin, 4, stride=2, padding=1),
            ]))
        self.final = nn.Sequential(ConvBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                   MatmulConv1d(down_dims[0], action_dim, 1))

    def blocks(self) -> list[FiLMResidualBlock]:
        """The FiLM blocks in the order ``forward`` runs them."""
        found = [b for level in self.down for b in level[:2]] + list(self.mid)
        return found + [b for level in self.up for b in level[:2]]

    def modulations(self, timesteps: torch.Tensor, global_cond: torch.Tensor) -> list[tuple[torch.Tensor, ...]]:
        """Every block's (scale, bias) for these diffusion steps (B,) and conditions (B, G).

        The sampler computes them for all its DDIM steps in one batch (the condition does not change
        while a chunk is denoised): one matrix product per block instead of one per block and step.
        """
        step = self.step_encoder(sinusoidal_embedding(timesteps.reshape(-1), self.step_embed_dim))
        cond = torch.cat([step.expand(global_cond.shape[0], -1), global_cond], dim=-1)
        return [block.modulation(cond) for block in self.blocks()]

    def forward(self, sample: torch.Tensor, timesteps: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        """Denoise ``sample`` at diffusion step(s) ``timesteps`` (one for the batch, or one per sample)."""
        timesteps = timesteps.reshape(-1).expand(sample.shape[0])
        return self.run(sample, self.modulations(timesteps, global_cond))

    def run(self, sample: torch.Tensor, modulations: list[tuple[torch.Tensor, ...]]) -> torch.Tensor:
        """The U-Net proper, given every block's modulation (``modulations``)."""
        x = sample.transpose(1, 2)  # (B, A, Tp)
        films = iter(modulations)
        skips = []
        for first, second, downsample in self.down:
            x = second(first(x, next(films)), next(films))
            skips.append(x)
            x = downsample(x)
        for mid in self.mid:
            x = mid(x, next(films))
        for first, second, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(second(first(x, next(films)), next(films)))
        return self.final(x).transpose(1, 2)
