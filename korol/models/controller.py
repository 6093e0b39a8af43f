"""The inverse-dynamics controller C(x_t, x_t+1) -> a_t (paper appendix "Inverse Dynamic
Controller", after KODex): an MLP of sizes [2n, 4n, 4n, 2n, n] with ReLU, on standardised robot
states, predicting the standardised action. Normalisation travels with the weights.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from korol.checkpoint import read_checkpoint, save_checkpoint
from korol.errors import KorolError

__all__ = ["InverseDynamics", "load_controller", "save_controller"]


class InverseDynamics(nn.Module):
    """C(x_t, x_t+1) -> a_t with its input and output normalisation as buffers."""

    def __init__(self, n: int, action_dim: int, widths: tuple[int, ...] = (4, 4, 2)) -> None:
        super().__init__()
        self.n, self.action_dim, self.widths = n, action_dim, tuple(widths)
        sizes = [2 * n, *(w * n for w in widths), action_dim]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(sizes) - 2:
                layers.append(nn.ReLU())
        self.net = nn.Sequential(*layers)
        for name, size in (("state_mean", n), ("state_std", n), ("action_mean", action_dim),
                           ("action_std", action_dim)):
            self.register_buffer(name, torch.zeros(size) if "mean" in name else torch.ones(size))

    def set_normalisation(self, state_mean, state_std, action_mean, action_std) -> None:
        """Set the standardisation (stds below 1e-6 are treated as 1: constant dimensions)."""
        def std(v):
            v = torch.as_tensor(np.asarray(v), dtype=torch.float32)
            return torch.where(v < 1e-6, torch.ones_like(v), v)

        self.state_mean.copy_(torch.as_tensor(np.asarray(state_mean), dtype=torch.float32))
        self.state_std.copy_(std(state_std))
        self.action_mean.copy_(torch.as_tensor(np.asarray(action_mean), dtype=torch.float32))
        self.action_std.copy_(std(action_std))

    def forward_normalised(self, x: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        """Return the standardised action (B, a) for raw states x, x_next (B, n)."""
        xs = (x - self.state_mean) / self.state_std
        xn = (x_next - self.state_mean) / self.state_std
        return self.net(torch.cat([xs, xn], dim=-1))

    def forward(self, x: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        """Return the action (B, a) in the simulator's units."""
        return self.forward_normalised(x, x_next) * self.action_std + self.action_mean

    @torch.no_grad()
    def act(self, x: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        """Return one action (a,) as float64 for numpy states (n,)."""
        xt = torch.as_tensor(np.asarray(x), dtype=torch.float32)[None]
        xn = torch.as_tensor(np.asarray(x_next), dtype=torch.float32)[None]
        return self(xt, xn)[0].double().numpy()


def save_controller(path: str | Path, model: InverseDynamics | None, task: str, **extra: Any) -> None:
    """Save a controller checkpoint (plain state dict and config; ``None``: pose tracking);
    ``extra`` holds e.g. the store's ``korol.checkpoint.provenance``."""
    if model is None:
        payload = {"kind": "pose_tracking", "task": task, **extra}
    else:
        payload = {"kind": "inverse_dynamics", "task": task, "n": model.n,
                   "action_dim": model.action_dim, "widths": list(model.widths),
                   "state_dict": model.state_dict(), **extra}
    save_checkpoint(path, payload)


def load_controller(path: str | Path, task: str | None = None) -> InverseDynamics | None:
    """Return the controller of a checkpoint (``None`` for a pose-tracking task), eval mode."""
    remedy = f"run korol-stage train-controller --task {task or '<task>'}"
    payload = read_checkpoint(path, "controller checkpoint", remedy)
    if task is not None and payload.get("task") != task:
        raise KorolError(f"{path}: a controller of task {payload.get('task')!r}, not {task!r}")
    if payload.get("kind") == "pose_tracking":
        return None
    model = InverseDynamics(payload["n"], payload["action_dim"], tuple(payload["widths"]))
    model.load_state_dict(payload["state_dict"])
    return model.eval()
