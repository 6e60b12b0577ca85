"""The velocity discriminator D and the pose style encoder P (SPEC 3)."""

from __future__ import annotations

import torch
from torch import nn

from personalize.model.config import ModelConfig
from personalize.model.generator import ConvBlock1d


def velocities(poses: torch.Tensor) -> torch.Tensor:
    """``(B, T, D)`` poses → frame-to-frame velocities, first frame zero."""
    return torch.cat([torch.zeros_like(poses[:, :1]), poses[:, 1:] - poses[:, :-1]], dim=1)


class Discriminator(nn.Module):
    """Strided 1D convs over pose velocities → a few realness scores per window."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        layers, c_in = [], config.pose_dim
        for c in config.disc_channels:
            layers.append(ConvBlock1d(c_in, c, stride=2))
            c_in = c
        self.body = nn.Sequential(*layers)
        self.score = nn.Conv1d(c_in, 1, 3, padding=1)

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B, T, D)`` z-normalized poses → ``(B, T / 2**len(disc_channels))`` scores."""
        return self.score(self.body(velocities(poses).transpose(1, 2))).squeeze(1)


class StyleEncoder(nn.Module):
    """Pose window → speaker logits (the style-consistency critic behind L_id)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config.style_encoder_channels
        self.body = nn.Sequential(
            ConvBlock1d(config.pose_dim, c, stride=2),
            ConvBlock1d(c, c, stride=2),
            ConvBlock1d(c, c, stride=2),
        )
        self.classify = nn.Linear(c, config.num_speakers)

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        """``(B, T, D)`` poses → ``(B, num_speakers)`` logits."""
        return self.classify(self.body(poses.transpose(1, 2)).mean(-1))

    def add_speaker(self) -> None:
        """Grow the classifier by one output; existing outputs keep their weights."""
        old = self.classify
        new = nn.Linear(old.in_features, old.out_features + 1).to(old.weight.device)
        with torch.no_grad():
            new.weight[:-1] = old.weight
            new.bias[:-1] = old.bias
            new.weight[-1] = old.weight.mean(0)
            new.bias[-1] = old.bias.mean()
        self.classify = new
