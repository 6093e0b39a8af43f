"""Behavior Cloning, the paper's "BC w GT" and "BC (image)" baselines, as the KOROL reference runs
them (``../shared/notes/baselines.md``, "BC"):

* an MLP (hidden 64, 128, 64, ReLU) maps the state s_t = [x_t, o_t] to the next one, s_{t+1};
  ``observation = gt``: o_t is the ground-truth object state and the loss is the MSE of the whole
  next state; ``observation = image``: o_t = f(y_t), the feature of an encoder built like KOROL's
  (``EncoderSettings``) and trained jointly, and the loss is on the robot part only;
* Adam, lr multiplied by ``lr_decay`` every ``lr_decay_every`` epochs; an epoch is one random
  transition per training demo (the reference's ``Dataset.__len__`` is the number of demos), in
  ceil(demos / ``batch_size``) batches of near-equal size;
* execution (the reference's): read o_0 (or encode the first frame), roll the MLP out open loop
  on its own predictions, hand the predicted robot states to the task's actuation. With the image
  variant the fed-back o part is never trained, which is why the paper's BC (image) is 0%
  everywhere. Re-planning every k steps (``evaluate_closed_loop``; ``bc-image`` sets k = 1)
  re-encodes the current frame with the measured robot state instead, as an image policy is
  normally used.

Departures, said beside their values in params.yaml: states are standardised with the store's
training statistics before the MLP (the reference's scaling is not in the notes), and the image
variant's CPU budget is a few hundred epochs, not the reference's 1001-2001.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator
from torch import nn

from korol.data.store import Store
from korol.methods import EncoderSettings, FitRun, ImageInput, Method, Observation, Settings, register
from korol.methods._fit import ObjectInputAgent, encoder_payload, fit_inputs
from korol.methods.korol import image_agent_parts
from korol.models.encoder import ObjectEncoder, encoder_adam
from korol.training.loop import EpochTrainee, fit_loop

__all__ = ["BcAgent", "BcMethod", "BcSettings", "StateMLP"]


class BcSettings(Settings):
    observation: Literal["gt", "image"] = "gt"  # gt: ground-truth object state; image: encoder feature
    encoder: EncoderSettings | None = None  # the image variant's encoder; null for gt
    hidden: tuple[int, ...] = Field((64, 128, 64), min_length=1)
    lr: float = Field(0.0001, gt=0)
    lr_decay: float = Field(0.9, gt=0, le=1)
    lr_decay_every: int = Field(50, gt=0)  # epochs
    batch_size: int = Field(8, gt=0)
    epochs: int = Field(1001, gt=0)
    validate_every: int = Field(50, gt=0)  # epochs between the val rows of the curve

    @model_validator(mode="after")
    def _encoder_iff_image(self) -> BcSettings:
        if (self.observation == "image") != (self.encoder is not None):
            raise ValueError("encoder: set it for observation image, null for gt")
        return self


class StateMLP(nn.Module):
    """s_t (standardised) -> s_{t+1} (standardised): Linear-ReLU layers of ``hidden`` widths."""

    def __init__(self, size: int, hidden: Sequence[int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = size
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, size))
        self.net = nn.Sequential(*layers)
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    def set_normalisation(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.std.copy_(torch.as_tensor(np.where(np.asarray(std) < 1e-6, 1.0, std), dtype=torch.float32))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Return the next state in the units of ``s``."""
        return self.net((s - self.mean) / self.std) * self.std + self.mean

    def loss(self, s: torch.Tensor, s_next: torch.Tensor, dims: int) -> torch.Tensor:
        """MSE of the standardised next state over its first ``dims`` entries (``s_next`` may
        hold only those)."""
        predicted = self.net((s - self.mean) / self.std)[:, :dims]
        target = (s_next[:, :dims] - self.mean[:dims]) / self.std[:dims]
        return ((predicted - target) ** 2).mean()


class BcAgent(ObjectInputAgent):
    """Rolls the MLP out from the current state (a planner: open loop, or re-planned)."""

    def __init__(self, mlp: StateMLP, n: int, encoder: ObjectEncoder | None = None,
                 image: ImageInput | None = None, with_dct: bool = False) -> None:
        super().__init__(encoder, image, with_dct)
        self.mlp, self.n = mlp.eval(), n

    @torch.no_grad()
    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        now = observations[-1]
        s = torch.cat([torch.from_numpy(np.asarray(now.robot_state, np.float32)), self.object_input(now)])[None]
        return self.rollout(s, steps_left)

    @torch.no_grad()
    def rollout(self, s: torch.Tensor, steps: int) -> np.ndarray:
        """Return the robot part (steps + 1, n) of the MLP rolled out on its own predictions
        from the state s (1, n + m)."""
        states = [s]
        for _ in range(steps):
            s = self.mlp(s)
            states.append(s)
        return torch.cat(states)[:, : self.n].double().cpu().numpy()


@register
class BcMethod(Method):
    name = "bc"
    Settings = BcSettings

    def fit(self, store: Store, run: FitRun) -> dict[str, float]:
        cfg: BcSettings = run.settings
        data = fit_inputs(store, run, cfg.encoder)
        device, rng, robot, n, train, encoder = data.device, data.rng, data.robot, data.n, data.train, data.encoder
        if encoder is None:
            obj = store.read("object_state")
            m = obj.shape[1]
            stats = [store.stats("robot_state"), store.stats("object_state")]
            mean = np.concatenate([s["mean"] for s in stats])
            std = np.concatenate([s["std"] for s in stats])
        else:
            m = cfg.encoder.feature_size
            rs = store.stats("robot_state")
            mean = np.concatenate([rs["mean"], np.zeros(m)])
            std = np.concatenate([rs["std"], np.ones(m)])
        mlp = StateMLP(n + m, cfg.hidden)
        mlp.set_normalisation(mean, std)
        mlp.to(device)
        modules = [mlp] + ([encoder] if encoder is not None else [])
        params = [p for mod in modules for p in mod.parameters()]
        optimiser = (torch.optim.Adam(params, lr=cfg.lr) if encoder is None
                     else encoder_adam(params, cfg.lr, device))
        scheduler = torch.optim.lr_scheduler.StepLR(optimiser, cfg.lr_decay_every, cfg.lr_decay)
        starts, ends = store.episode_starts, store.episode_ends

        def states(frames: np.ndarray, train_mode: bool) -> torch.Tensor:
            x = torch.from_numpy(robot[frames]).to(device)
            if encoder is None:
                return torch.cat([x, torch.from_numpy(obj[frames]).to(device)], dim=1)
            return torch.cat([x, data.features(frames, train_mode)], dim=1)

        def step_loss(frames: np.ndarray, train_mode: bool) -> torch.Tensor:
            s = states(frames, train_mode)
            if encoder is not None:  # the next state's o part is not a target (reference): its
                # frame is not encoded (that doubled the step's time and fed BatchNorm's running
                # statistics the next frames too)
                return mlp.loss(s, torch.from_numpy(robot[frames + 1]).to(device), n)
            return mlp.loss(s, states(frames + 1, train_mode), n + m)

        def train_epoch(epoch: int) -> dict[str, float]:
            mlp.train()
            order = rng.permutation(train)
            if len(order) == 1:  # BatchNorm cannot train on a batch of one: two draws
                order = np.repeat(order, 2)
            t = rng.integers(0, ends[order] - starts[order] - 1)  # one transition (t, t+1) per demo
            frames = starts[order] + t
            losses = []
            # ceil(E / batch_size) batches of near-equal size (8 x 5 at 40 demos): no batch of one
            # for BatchNorm when E is one more than a multiple of the batch size
            for batch in np.array_split(frames, -(-len(frames) // cfg.batch_size)):
                loss = step_loss(batch, True)
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                losses.append(loss.item())
            scheduler.step()
            return {"train_loss": float(np.mean(losses)), "lr": scheduler.get_last_lr()[0]}

        def validate(epoch: int) -> dict[str, float]:
            agent = BcAgent(mlp, n, encoder, None, data.with_dct)
            return {"val_plan_rms": _val_plan_rms(agent, store, robot, states)}

        def payload() -> dict[str, Any]:
            return {**run.header(store, self.name), "n": n, "m": m, "mlp": mlp.cpu().state_dict(),
                    "hidden": list(cfg.hidden),
                    **encoder_payload(encoder, cfg.encoder and cfg.encoder.channels, store.depth_clip)}

        trainee = EpochTrainee(train_epoch, validate, payload, modules, [optimiser], [scheduler])
        history = fit_loop(run, store, trainee, cfg.epochs, cfg.validate_every, rng,
                           ["epoch", "train_loss", "val_plan_rms", "lr"], device, run.stop_after)
        if history is None:
            return {}  # stopped early (FitRun.stop_after)
        return {"final_train_loss": history[-1]["train_loss"], "final_val_plan_rms": history[-1]["val_plan_rms"],
                "epochs": cfg.epochs, "steps": cfg.epochs * -(-len(train) // cfg.batch_size)}

    def load(self, payload: Mapping[str, Any], spec: Any) -> BcAgent:
        mlp = StateMLP(payload["n"] + payload["m"], payload["hidden"])
        mlp.load_state_dict(payload["mlp"])
        if "encoder" not in payload:
            return BcAgent(mlp, payload["n"])
        encoder, image, with_dct = image_agent_parts(payload)
        return BcAgent(mlp, payload["n"], encoder, image, with_dct)


@torch.no_grad()
def _val_plan_rms(agent: BcAgent, store: Store, robot: np.ndarray, states) -> float:
    """Return the mean RMS of the open-loop rollout from each held-out episode's first frame
    against its demo (what execution does)."""
    errors = []
    for e in store.val_episodes:
        start, end = int(store.episode_starts[e]), int(store.episode_ends[e])
        planned = agent.rollout(states(np.array([start]), False), end - start - 1)
        errors.append(float(np.sqrt(np.mean((planned - robot[start:end]) ** 2))))
    return float(np.mean(errors))
