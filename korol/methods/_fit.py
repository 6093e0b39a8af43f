"""What the baselines that run on ground truth or on images (BC, NDP, Diffusion Policy) share:
what they read from a store before fitting (the seeded RNGs, the robot states, and for an image
variant the encoder, built like KOROL's by ``korol.models.build.build_encoder``, with the
frames it encodes), the encoder's part of their checkpoints, and the agent's object input (the
ground-truth object state, or the encoder's feature of the current frame)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from korol.data.dct import model_input
from korol.data.store import Store
from korol.methods import Agent, FitRun, ImageInput, Observation
from korol.methods.korol import encode_observation
from korol.models.encoder import ObjectEncoder

__all__ = ["FitInputs", "ObjectInputAgent", "encoder_payload", "fit_inputs"]


@dataclass
class FitInputs:
    device: torch.device
    rng: np.random.Generator
    robot: np.ndarray  # (T, n) float32
    train: np.ndarray  # training episode indices
    encoder: ObjectEncoder | None
    with_dct: bool
    rgbd: np.ndarray | None = None
    dct: np.ndarray | None = None
    goal: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.robot.shape[1]

    def features(self, frames: np.ndarray, train_mode: bool) -> torch.Tensor:
        """Return the encoder's features (len(frames), m) of stored frames, in train or eval mode."""
        assert self.encoder is not None and self.rgbd is not None
        self.encoder.train(train_mode)
        images = model_input(self.rgbd[frames], self.dct[frames] if self.dct is not None else None,
                             with_dct=self.with_dct)
        goal = torch.from_numpy(self.goal[frames]).to(self.device) if self.goal is not None else None
        return self.encoder(torch.from_numpy(images).to(self.device), goal)


def fit_inputs(store: Store, run: FitRun, encoder_settings: Any) -> FitInputs:
    """Seed torch and numpy with the run's seed and read the store (the frames only for an image
    variant, ``encoder_settings`` not None)."""
    from korol.models.build import build_encoder, resolve_device

    device = resolve_device(run.device)
    torch.manual_seed(run.seed)
    rng = np.random.default_rng(run.seed)
    inputs = FitInputs(device, rng, store.read("robot_state"), np.asarray(store.train_episodes), None, False)
    if encoder_settings is not None:
        inputs.encoder = build_encoder(encoder_settings, store).to(device)
        inputs.with_dct = encoder_settings.channels == "rgbd+dct"
        inputs.rgbd = store.read("rgbd")
        inputs.dct = store.read("dct") if inputs.with_dct else None
        inputs.goal = store.read("goal") if store.has("goal") else None
    return inputs


def encoder_payload(encoder: ObjectEncoder | None, channels: str | None, depth_clip: float) -> dict[str, Any]:
    """The checkpoint keys of an image variant's encoder (read back by
    ``korol.methods.korol.image_agent_parts``); none for a ground-truth variant."""
    if encoder is None:
        return {}
    return {"encoder": encoder.cpu().state_dict(), "encoder_config": encoder.config, "channels": channels,
            "depth_clip": depth_clip}


class ObjectInputAgent(Agent):
    """An agent whose object input is the ground-truth object state or, with an encoder, the
    feature of the current frame and goal; it declares the observations that takes."""

    def __init__(self, encoder: ObjectEncoder | None = None, image: ImageInput | None = None,
                 with_dct: bool = False) -> None:
        self.encoder, self.image, self.with_dct = encoder, image, with_dct
        self.needs = frozenset({"robot_state", "rgbd", "goal"} if encoder is not None
                               else {"robot_state", "object_state"})

    @torch.no_grad()
    def object_input(self, obs: Observation) -> torch.Tensor:
        if self.encoder is None:
            return torch.from_numpy(np.asarray(obs.object_state, np.float32))
        return encode_observation(self.encoder, obs, self.with_dct)

    def feature_encoder(self) -> tuple[ObjectEncoder, bool] | None:
        return (self.encoder, self.with_dct) if self.encoder is not None else None
