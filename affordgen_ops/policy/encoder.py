"""DP3's observation encoder: a per-point MLP with max pooling for the cloud, a small MLP for the state.

DP3 ("PointNetEncoderXYZ") uses xyz only, no colour, and LayerNorm rather than BatchNorm, so a
batch of one behaves as a batch of many. One observation step becomes point_feature_dim +
state_feature_dim numbers (64 + 64); the To steps are concatenated into the denoiser's condition.
"""

from __future__ import annotations

import torch
from torch import nn


class PointCloudEncoder(nn.Module):
    """(B, N, 3) points -> (B, out_dim): Linear+LayerNorm+ReLU per point, max over points, Linear+LayerNorm."""

    def __init__(self, channels: tuple[int, ...] = (64, 128, 256), out_dim: int = 64) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = 3
        for c in channels:
            layers += [nn.Linear(width, c), nn.LayerNorm(c), nn.ReLU()]
            width = c
        self.per_point = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(width, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.projection(self.per_point(points).amax(dim=-2))


class StateEncoder(nn.Module):
    """(B, D) joint state -> (B, out_dim): DP3's Linear-ReLU-Linear."""

    def __init__(self, state_dim: int, out_dim: int = 64) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(state_dim, out_dim), nn.ReLU(), nn.Linear(out_dim, out_dim))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.mlp(state)


class ObservationEncoder(nn.Module):
    """(B, To, N, 3) clouds and (B, To, D) states -> the global condition (B, To x (64 + 64))."""

    def __init__(self, state_dim: int, point_channels: tuple[int, ...], point_feature_dim: int,
                 state_feature_dim: int) -> None:
        super().__init__()
        self.points = PointCloudEncoder(point_channels, point_feature_dim)
        self.state = StateEncoder(state_dim, state_feature_dim)
        self.step_dim = point_feature_dim + state_feature_dim

    def step_features(self, point_cloud: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """One observation step: (B, N, 3), (B, D) -> (B, 64 + 64)."""
        return torch.cat([self.points(point_cloud), self.state(state)], dim=-1)

    def forward(self, point_cloud: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        batch, steps = state.shape[:2]
        features = self.step_features(point_cloud.flatten(0, 1), state.flatten(0, 1))
        return features.reshape(batch, steps * self.step_dim)
