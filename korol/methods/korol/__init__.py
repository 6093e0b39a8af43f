"""KOROL (the paper's method): an object-feature extractor f_theta learned through the rollout of
a Koopman operator K (Algorithm 1, ``korol.methods.korol.train``). A planner: it observes the robot
state, the RGB-D frame and the goal; o_0 = f_theta(y_0), z_0 = lift(x_0, o_0), z_{t+1} = K z_t,
and the plan is the unlifted robot states (eqs. 3-4).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from korol.data.dct import model_input
from korol.data.store import Store
from korol.errors import KorolError
from korol.koopman import lifted_dim, one_step_residuals, plan, predict_object
from korol.methods import Agent, EncoderSettings, FitRun, ImageInput, Method, Observation, Settings, register
from korol.models.encoder import ObjectEncoder

__all__ = ["KorolAgent", "KorolMethod", "KorolSettings", "encode_observation", "image_agent_parts"]


class KorolSettings(Settings):
    """Algorithm 1's settings (``korol.methods.korol.train`` says what each one does, and
    ``korol.methods.korol.schedule`` how the epochs are spent)."""

    encoder: EncoderSettings = Field(default_factory=EncoderSettings)
    horizon: int = Field(40, gt=0)  # N of eq. 5
    batch_size: int = Field(8, gt=0)
    epochs: int = Field(40, gt=0)
    sampling: Literal["windows", "demos"] = "windows"  # an epoch: iterations_per_epoch batches | passes over the demos
    iterations_per_epoch: int = Field(20, gt=0)  # sampling windows only
    passes: int = Field(1, gt=0)  # sampling demos only: one window per demo per pass (the reference)
    refit_every: int = Field(20, ge=0)  # M of Algorithm 1; 0: fit K once before training only
    refit_offset: int = Field(0, ge=0)  # refit after c epochs when (c - offset) % M == 0 (reference: 1)
    first_frame_fraction: float = Field(0.5, ge=0, le=1)  # windows per batch starting at t0 = 0 (reference: 0)
    lr: float = Field(0.001, gt=0)
    lr_schedule: Literal["linear", "step"] = "linear"
    lr_final_fraction: float = Field(0.1, gt=0, le=1)  # linear: lr * this at the last epoch
    lr_decay: float = Field(0.9, gt=0, le=1)  # step: lr * lr_decay ** (epoch // lr_decay_every)
    lr_decay_every: int = Field(10, gt=0)
    optimiser_per_epoch: bool = False  # re-create Adam every epoch (the reference)
    ridge: float = Field(0.001, ge=0)  # K = A pinv(G + ridge I); the reference: 0
    loss: Literal["sum", "reference"] = "sum"  # sum over steps and dims, mean over windows | the reference's
    loss_weights: Literal["none", "std"] = "std"  # none: the reference's L1; std: each state dim over its std
    feature_loss_every: int = Field(0, ge=0)  # > 0: also match K's object part to f_theta every k steps
    # K learned end to end (not in the paper; "Going with the Flow", arXiv 2602.07413): a parameter
    # trained by the same rollout loss at k_lr (scaled by the schedule as lr is), from the least-
    # squares fit or the identity, still refitted every refit_every epochs when that is > 0
    k_update: Literal["refit", "gradient"] = "refit"
    k_init: Literal["lstsq", "identity"] = "lstsq"  # k_update gradient only
    k_lr: float = Field(1e-4, gt=0)
    validate_every: int = Field(5, gt=0)  # epochs between validations (and the last epoch)
    select: Literal["last", "best"] = "last"  # the saved (f_theta, K): the last epoch's, or the lowest val_plan_rms

    @model_validator(mode="after")
    def _k_init_needs_gradient(self) -> KorolSettings:
        if self.k_init == "identity" and self.k_update != "gradient":
            raise ValueError("k_init identity: a K that is only refitted starts from the least-squares fit; "
                             "set k_update: gradient")
        return self


def image_agent_parts(payload: Mapping[str, Any]) -> tuple[ObjectEncoder, ImageInput, bool]:
    """Return the encoder (eval mode), the image input and whether the DCT channels are used,
    of a checkpoint that stores ``encoder``, ``encoder_config``, ``channels`` and ``depth_clip``."""
    encoder = ObjectEncoder(**payload["encoder_config"])
    encoder.load_state_dict(payload["encoder"])
    image = ImageInput(int(payload["encoder_config"]["image_size"]), float(payload["depth_clip"]))
    return encoder.eval(), image, payload["channels"] == "rgbd+dct"


@torch.no_grad()
def encode_observation(encoder: ObjectEncoder, obs: Observation, with_dct: bool) -> torch.Tensor:
    """Return the feature (m,) of an observation's frame and goal, as training encodes stored ones."""
    image = torch.from_numpy(model_input(obs.rgbd, with_dct=with_dct))[None]
    goal = obs.goal
    goal_t = torch.from_numpy(goal.astype(np.float32))[None] if goal is not None and goal.size else None
    return encoder(image, goal_t)[0]


class KorolAgent(Agent):
    """Plans from the current frame: o_0 = f_theta(y_0), K rolls the lifted state out."""

    needs = frozenset({"robot_state", "rgbd", "goal"})

    def __init__(self, encoder: ObjectEncoder, K: np.ndarray, image: ImageInput, with_dct: bool) -> None:
        self.encoder, self.image, self.with_dct = encoder.eval(), image, with_dct
        self.K = np.asarray(K, np.float64)
        self._last: tuple[Observation, np.ndarray] | None = None  # one encoding per observation

    def feature(self, obs: Observation) -> np.ndarray:
        """Return the object feature (m,) of an observation's frame (and goal)."""
        if self._last is None or self._last[0] is not obs:
            self._last = (obs, encode_observation(self.encoder, obs, self.with_dct).double().numpy())
        return self._last[1]

    def watched(self, obs: Observation) -> np.ndarray:
        return self.feature(obs)

    def predict_watched(self, robot_state: np.ndarray, watched: np.ndarray) -> np.ndarray:
        return predict_object(self.K, robot_state, watched)

    def watched_residuals(self, store: Store) -> list[np.ndarray]:
        return one_step_residuals(self.K, ((store.episode(int(e), "robot_state"), self.store_features(store, int(e)))
                                           for e in store.train_episodes))

    @torch.no_grad()
    def store_features(self, store: Store, episode: int, goal_dim: int | None = None, batch: int = 64) -> np.ndarray:
        """Return the features (T, m) of a store episode's frames, as ``feature`` encodes them
        (``goal_dim``: the goals zero-padded to that width, as a multi-task agent pads them)."""
        rgbd = store.episode(episode, "rgbd")
        dct = store.episode(episode, "dct") if self.with_dct and store.has("dct") else None
        goal = store.episode(episode, "goal") if store.has("goal") else np.zeros((len(rgbd), 0), np.float32)
        if goal_dim is not None:
            goal = np.pad(goal, ((0, 0), (0, goal_dim - goal.shape[1])))
        out = []
        for i in range(0, len(rgbd), batch):
            image = torch.from_numpy(model_input(rgbd[i:i + batch], None if dct is None else dct[i:i + batch],
                                                 with_dct=self.with_dct))
            g = torch.from_numpy(goal[i:i + batch].astype(np.float32)) if goal.shape[1] else None
            out.append(self.encoder(image, g).double().numpy())
        return np.concatenate(out)

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        now = observations[-1]
        return plan(self.K, now.robot_state, self.feature(now), steps_left)

    def feature_encoder(self) -> tuple[ObjectEncoder, bool]:
        return self.encoder, self.with_dct


@register
class KorolMethod(Method):
    name = "korol"
    Settings = KorolSettings

    def fit(self, store: Store, run: FitRun) -> dict[str, float]:
        from korol.methods.korol.train import train_korol

        return train_korol(store, run)

    def load(self, payload: Mapping[str, Any], spec: Any) -> KorolAgent:
        encoder, image, with_dct = image_agent_parts(payload)
        K = payload["K"].numpy()
        if K.shape[0] != lifted_dim(payload["n"], payload["encoder_config"]["feature_size"]):
            raise KorolError(f"{spec.name}: the KOROL checkpoint's K and encoder disagree in size; retrain")
        return KorolAgent(encoder, K, image, with_dct)
