"""The denoiser of Diffusion Policy (Chi et al. 2023, "Diffusion Policy: Visuomotor Policy Learning
via Action Diffusion", section IV-A and its 1-D temporal CNN): a 1-D U-Net over a trajectory of
states (B, T, D), conditioned by FiLM on the diffusion step and the flattened observations.

* The step k enters as a sinusoidal embedding (``step_dim``) through Linear - Mish - Linear
  (4 x ``step_dim`` hidden); it is concatenated with the observation vector into the condition c.
* Each residual block: Conv1d(kernel) - GroupNorm(``groups``) - Mish, then FiLM (a Mish and a
  Linear map c to a per-channel scale and bias: ``scale * h + bias``), a second conv block, and a
  residual path (a 1x1 conv when the channel count changes).
* Down path: per level (``down_dims``) two residual blocks, then a stride-2 conv (not after the
  last level); two residual blocks in the middle; up path: the skip concatenated, two residual
  blocks, a stride-2 transposed conv; a last conv block and a 1x1 conv back to D channels.

The KOROL reference uses this layout at down dims 256 / 512 / 1024, kernel 5, 8 groups and a
256-d step embedding (66-81 M parameters); the horizon must be divisible by 2^(levels - 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["ConditionalUnet1D"]


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000) * torch.arange(half, device=k.device, dtype=torch.float32) / (half - 1))
        angles = k.float()[:, None] * freqs[None]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class ConvBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, kernel: int, groups: int) -> None:
        super().__init__(nn.Conv1d(cin, cout, kernel, padding=kernel // 2), nn.GroupNorm(groups, cout), nn.Mish())


class FilmResidualBlock(nn.Module):
    """Two conv blocks with FiLM (scale and bias from the condition) between them."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.first, self.second = ConvBlock(cin, cout, kernel, groups), ConvBlock(cout, cout, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.residual = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.first(h)
        scale, bias = self.film(cond)[:, :, None].chunk(2, dim=1)  # (B, C, 1) each
        return self.second(scale * out + bias) + self.residual(h)


class ConditionalUnet1D(nn.Module):
    """eps_theta(a_k, k, c): noisy trajectories (B, T, D), steps (B,), condition (B, cond_dim)."""

    def __init__(self, dim: int, cond_dim: int, down_dims: Sequence[int] = (256, 512, 1024), kernel: int = 5,
                 groups: int = 8, step_dim: int = 256) -> None:
        super().__init__()
        self.levels = len(down_dims)
        self.step = nn.Sequential(SinusoidalEmbedding(step_dim), nn.Linear(step_dim, 4 * step_dim), nn.Mish(),
                                  nn.Linear(4 * step_dim, step_dim))
        c = step_dim + cond_dim
        widths = [dim, *down_dims]
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(zip(widths[:-1], widths[1:])):
            last = i == len(down_dims) - 1
            self.down.append(nn.ModuleList([
                FilmResidualBlock(cin, cout, c, kernel, groups), FilmResidualBlock(cout, cout, c, kernel, groups),
                nn.Identity() if last else nn.Conv1d(cout, cout, 3, stride=2, padding=1)]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([FilmResidualBlock(mid, mid, c, kernel, groups) for _ in range(2)])
        self.up = nn.ModuleList()
        for cout, cin in reversed(list(zip(down_dims[:-1], down_dims[1:]))):
            self.up.append(nn.ModuleList([
                FilmResidualBlock(2 * cin, cout, c, kernel, groups), FilmResidualBlock(cout, cout, c, kernel, groups),
                nn.ConvTranspose1d(cout, cout, 4, stride=2, padding=1)]))
        self.out = nn.Sequential(ConvBlock(down_dims[0], down_dims[0], kernel, groups), nn.Conv1d(down_dims[0], dim, 1))

    def forward(self, sample: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if sample.shape[1] % 2 ** (self.levels - 1):
            raise ValueError(f"horizon {sample.shape[1]} is not divisible by {2 ** (self.levels - 1)}")
        k = torch.as_tensor(k, device=sample.device).reshape(-1).expand(sample.shape[0])  # one step, or one each
        c = torch.cat([self.step(k), cond], dim=-1)
        h = sample.transpose(1, 2)  # (B, D, T)
        skips = []
        for first, second, down in self.down:
            h = second(first(h, c), c)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, c)
        for first, second, up in self.up:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(second(first(h, c), c))
        return self.out(h).transpose(1, 2)
