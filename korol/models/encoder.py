"""KOROL's object-feature extractor f_theta (paper, Method and Table "Hyperparameters of KOROL
Training"): a ResNet over RGB-D (4 channels) or RGB-D plus its DCT (8 channels), global average
pooling, and a head to the m-dimensional object feature. For tasks with a goal, a harmonic
embedding of the 3-D goal (2 frequencies: sin and cos of x * 2^k, k = 0, 1, plus x itself, 15
dims, as PyTorch3D's ``HarmonicEmbedding``) joins the pooled feature before the head. No
pretrained weights are fetched. Input standardisation (per channel for RGB-D, per coefficient for
the DCT, from the store's training stats) is kept as buffers, so it travels with the weights.
"""

from __future__ import annotations

import torch
import torchvision
from torch import nn

from korol.errors import KorolError

__all__ = ["HarmonicEmbedding", "ObjectEncoder"]

BACKBONES = {"resnet18": 512, "resnet34": 512, "resnet50": 2048}


class HarmonicEmbedding(nn.Module):
    """x (..., d) -> [sin(x_i 2^k), cos(x_i 2^k), x]: d * (2 * n_harmonics + 1) dims."""

    def __init__(self, n_harmonics: int = 2) -> None:
        super().__init__()
        self.register_buffer("frequencies", 2.0 ** torch.arange(n_harmonics, dtype=torch.float32))

    def output_dim(self, d: int) -> int:
        return d * (2 * len(self.frequencies) + 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        embed = (x[..., None] * self.frequencies).flatten(-2)  # (..., d * n_harmonics), d-major
        return torch.cat([embed.sin(), embed.cos(), x], dim=-1)


class ObjectEncoder(nn.Module):
    """f_theta: image (B, C, H, W) [+ goal (B, g)] -> object feature (B, m).

    ``feature_map`` gives the last convolutional stage (B, 512, h, w) for class activation maps.
    """

    def __init__(
        self,
        in_channels: int,
        feature_size: int,
        image_size: int,
        goal_dim: int = 0,
        backbone: str = "resnet18",
        head_hidden: int = 128,
    ) -> None:
        super().__init__()
        if backbone not in BACKBONES:
            raise KorolError(f"unknown backbone {backbone!r}; known: {', '.join(BACKBONES)}")
        if in_channels not in (4, 8):
            raise KorolError(f"the encoder takes 4 (RGB-D) or 8 (RGB-D + DCT) channels, got {in_channels}")
        self.config = {"in_channels": in_channels, "feature_size": feature_size, "image_size": image_size,
                       "goal_dim": goal_dim, "backbone": backbone, "head_hidden": head_hidden}
        net = getattr(torchvision.models, backbone)(weights=None)
        net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.stages = nn.Sequential(net.layer1, net.layer2, net.layer3, net.layer4)
        self.harmonic = HarmonicEmbedding(2) if goal_dim else None
        goal_embed = self.harmonic.output_dim(goal_dim) if self.harmonic is not None else 0
        self.head = nn.Sequential(
            nn.Linear(BACKBONES[backbone] + goal_embed, head_hidden), nn.ReLU(),
            nn.Linear(head_hidden, feature_size),
        )
        self.register_buffer("input_mean", torch.zeros(in_channels, image_size, image_size))
        self.register_buffer("input_std", torch.ones(in_channels, image_size, image_size))

    def set_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the input standardisation, broadcastable to (C, H, W); tiny stds count as 1."""
        mean = torch.as_tensor(mean, dtype=torch.float32).expand_as(self.input_mean)
        std = torch.as_tensor(std, dtype=torch.float32).expand_as(self.input_std)
        self.input_mean.copy_(mean)
        self.input_std.copy_(torch.where(std < 1e-6, torch.ones_like(std), std))

    def feature_map(self, image: torch.Tensor) -> torch.Tensor:
        """Return the last convolutional stage's map (B, C_last, h, w)."""
        x = (image - self.input_mean) / self.input_std
        return self.stages(self.stem(x))

    def forward(self, image: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        pooled = self.feature_map(image).mean(dim=(-2, -1))  # (B, C_last)
        if self.harmonic is not None:
            if goal is None:
                raise KorolError("this encoder was built for a task with a goal: pass the goal")
            pooled = torch.cat([pooled, self.harmonic(goal)], dim=-1)
        return self.head(pooled)
