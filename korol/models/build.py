"""Building an image encoder from its settings (``korol.models.settings.EncoderSettings``): a fresh
``ObjectEncoder`` standardised with a store's training statistics (``build_encoder``), and the
torch device of ``base.device``."""

from __future__ import annotations

import torch

from korol.data.store import Store
from korol.errors import KorolError
from korol.models.encoder import ObjectEncoder
from korol.models.settings import EncoderSettings

__all__ = ["build_encoder", "new_encoder", "resolve_device"]


def resolve_device(name: str) -> torch.device:
    """Return the torch device of ``base.device`` (``auto``: CUDA when there is one)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise KorolError("base.device is cuda but no CUDA device is visible: set base.device=cpu")
    return torch.device(name)


def new_encoder(cfg: EncoderSettings, size: int, goal_dim: int) -> ObjectEncoder:
    """Return a fresh, unstandardised encoder of these settings for ``size`` px images."""
    return ObjectEncoder(8 if cfg.channels == "rgbd+dct" else 4, cfg.feature_size, size, goal_dim, cfg.backbone,
                         stages=cfg.stages, head=cfg.head, norm=cfg.norm, precision=cfg.precision,
                         pool=cfg.pool, keypoints=cfg.keypoints, keypoint_depth=cfg.keypoint_depth,
                         coords=cfg.coords, shift=cfg.shift)


def build_encoder(cfg: EncoderSettings, store: Store) -> ObjectEncoder:
    """Return a fresh encoder for the store's images, standardised with its training stats."""
    with_dct = cfg.channels == "rgbd+dct"
    size = store.array("rgbd").shape[-1]
    goal_dim = store.array("goal").shape[1] if store.has("goal") else 0
    encoder = new_encoder(cfg, size, goal_dim)
    rgbd = store.stats("rgbd")
    mean = [torch.as_tensor(rgbd["mean"] / 255.0).view(4, 1, 1).expand(4, size, size)]
    std = [torch.as_tensor(rgbd["std"] / 255.0).view(4, 1, 1).expand(4, size, size)]
    if with_dct:
        dct = store.stats("dct")
        mean.append(torch.as_tensor(dct["mean"]))
        std.append(torch.as_tensor(dct["std"]))
    encoder.set_normalisation(torch.cat(mean), torch.cat(std))
    return encoder
